"""The global methods, one module each; every module registers its entry in ``GLOBAL_METHODS``."""
