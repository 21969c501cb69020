"""One package per process; each has a ``__main__.py`` with ``main()``."""
