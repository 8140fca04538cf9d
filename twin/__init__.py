"""The digital twin: rigid-body dynamics of the cube monolayer, its observables and fits."""
