"""hilmpc: model-predictive hardware-in-the-loop control of drilling test stands.

The public API (numpydoc in each function)::

    import hilmpc
    sc = hilmpc.load_scenario("stick_slip", operation__weight_on_bit="120 kN")
    res = hilmpc.simulate(sc)               # a Result: t, signals (SI), metrics
    res.metrics["stick_slip"]["period_s"]; res.plot(); res.save("out/stick_slip")
    hil = hilmpc.run_hil("hil_phases", reference=True)   # one HIL run and its fidelity
    hilmpc.run("hil_phases", out="results/hil_phases")   # what `hilmpc run` does
    hilmpc.sweep("hil_delay_sweep", jobs=2)
    hilmpc.generate_controller("hil_phases", "ctl")       # the C99 project, built
    hilmpc.modes("reference_string", dofs=["torsion", "axial"])
    hilmpc.well_path("models/wells/j_well.csv"); hilmpc.torque_drag(survey, model)
"""

from hilmpc.version import __version__

_API = ("Result", "generate_controller", "load_metrics", "load_scenario", "modes", "run",
        "run_hil", "simulate", "sweep", "torque_drag", "well_path")
_ERRORS = ("InputError", "NumericalFailure", "RunFailure")
__all__ = ["__version__", *_ERRORS, *_API]


def __getattr__(name: str):
    """The API's names load :mod:`hilmpc.api` (and with it casadi and the models) on first
    use, so that ``import hilmpc.<module>`` and the command line load only what they use."""
    if name in _API:
        from hilmpc import api

        return getattr(api, name)
    if name in _ERRORS:
        from hilmpc import errors

        return getattr(errors, name)
    raise AttributeError(f"module 'hilmpc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
