"""palpate: hybrid force/motion control on unknown rigid surfaces from joint positions only."""

__version__ = "0.1.0"

__all__ = ["Controller", "__version__"]


def __getattr__(name):
    # the controller pulls in numba kernels: import it only when asked for
    if name == "Controller":
        from palpate.control.realtime import Controller

        return Controller
    raise AttributeError(f"module 'palpate' has no attribute {name!r}")
