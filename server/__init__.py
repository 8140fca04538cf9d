"""shakelab's service: storage, REST API, run manager and the command line. No physics inside."""

__version__ = "0.1.0"
