"""The ICP loop's framework: the driver (``loop.ICP``), stop criteria, pyramid levels and the inspector hooks.

Nothing is imported here: ``registration.icp.loop`` (the driver) depends on the backends, which
depend on ``criteria``, ``multiscale`` and ``hooks``.
"""


def __getattr__(name: str) -> type:
    if name == "ICP":  # ``from registration.icp import ICP``, without importing the driver eagerly
        from .loop import ICP

        return ICP
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
