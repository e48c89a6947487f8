"""Velocity-loop commissioning of servo drives (Giacomelli et al., IFAC 2018) over CANopen.

The library (:mod:`commissioning.api`; the ``commission`` command is a thin layer over it)::

    from commissioning import commission, analyze, apply, Limits, TuningOptions, Result

    result = commission(interface="socketcan", channel="can0", node_id=3,
                        limits=Limits(torque_nm=5, speed_rad_s=200, position_rad=50,
                                      max_step_rad_s=100, motor_inertia_kg_m2=2.8e-4))
"""

__version__ = "0.1.0"

__all__ = ["Limits", "Result", "TuningOptions", "__version__", "analyze", "apply", "commission"]

_FROM = {"commission": "api", "analyze": "api", "apply": "api",
         "Limits": "method", "TuningOptions": "method", "Result": "method"}


def __getattr__(name: str):
    # Lazy, so that ``import commissioning.cli`` does not load numpy, scipy and canopen up front.
    if name in _FROM:
        import importlib

        return getattr(importlib.import_module(f".{_FROM[name]}", __name__), name)
    raise AttributeError(f"module 'commissioning' has no attribute {name!r}")
