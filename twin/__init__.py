"""The digital twin: rigid-body dynamics of the cube monolayer, its observables and fits."""

from twin.numba_cache import choose_cache_dir

# before any kernel module is imported: numba reads its cache folder when a cached function is defined
choose_cache_dir()
