"""nmrf — reachset-conformant human–robot collision models and impact-force verification.

The library's face (everything here is imported lazily, so ``nmrf --help`` stays fast):

* ``load_model("paper" | PATH)``, ``load_robot("lwa4p" | URDF, tool=(L, R))``;
* ``OnlineVerifier`` and its ``Decision``: the verification inside a control loop (paper Alg. 1);
* ``reach(...)``: reachable impact forces of one model (paper Sec. III-A; the module
  ``nmrf.reach`` is itself callable as this function);
* ``identify(...)``: a reachset-conformant model from collision cases (paper Sec. III-B);
* ``conform(...)``: is every measured case inside its reachable set.

Example::

    import nmrf
    robot, model = nmrf.load_robot("lwa4p"), nmrf.load_model("paper")
    v = nmrf.OnlineVerifier(robot, model, path_t, path_q, f_tra_lim=220.0, f_qs_lim=140.0)
    every cycle:  v.hand(t_frame, xyz) for each new frame;  d = v.step(t);  send d.q, d.qd

Package layout (each top-level folder of the repository is one subpackage):

* ``nmrf`` (folder ``nmrf/``): sets and the reachability engine.
* ``nmrf.models`` (folder ``models/``): state-space collision models and the model file.
* ``nmrf.pipeline`` (folder ``pipeline/``): recordings, stages, simulation, verification.
* ``nmrf.cli`` (folder ``cli/``): the ``nmrf`` command line.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:                                           # pragma: no cover
    from .pipeline.verification.online import Decision, OnlineVerifier

__all__ = ["Decision", "OnlineVerifier", "__version__", "conform", "identify", "load_model", "load_robot", "reach"]


def __getattr__(name: str) -> Any:
    if name in ("OnlineVerifier", "Decision"):
        from .pipeline.verification import online
        return getattr(online, name)
    if name == "reach":
        import importlib
        return importlib.import_module(".reach", __name__)      # a module that is callable as _reach
    raise AttributeError(f"module 'nmrf' has no attribute {name!r}")


def load_model(name_or_path: Any = "paper"):
    """A collision model file.

    Parameters
    ----------
    name_or_path : str or path
        ``"paper"`` (Table I of the paper) or the path of an nmrf-model JSON file.

    Returns
    -------
    ModelFile
        With ``unconstrained`` and ``constrained`` sections (either may be None).
    """
    from .models import modelfile
    return modelfile.load(name_or_path)


def load_robot(name_or_urdf: Any = "lwa4p", tool: tuple[float, float] | None = None, tip_link: str | None = None,
               acc_limit: float | None = None):
    """A robot arm with its tool, as the verification sees it.

    Parameters
    ----------
    name_or_urdf : str or path
        A built-in name (``"lwa4p"``) or the path of a URDF file.
    tool : (float, float), optional
        Tool on the flange axis, length and radius [m]; default: a URDF's tool link, else the
        sample tool (an F/T sensor plus a blunt impactor); ``(0, 0)`` for none.
    tip_link : str, optional
        URDF only: the chain's last link (default: the one leaf link).
    acc_limit : float, optional
        URDF only: acceleration limit [rad/s²] of joints whose URDF gives none.

    Returns
    -------
    SerialRobot
        Kinematics, joint limits and collision capsules (tool included).
    """
    import math

    from nmrf.conventions import QDD_MAX_DEFAULT
    from nmrf.errors import InputError

    from .models.urdf import default_tool, resolve_robot
    acc = QDD_MAX_DEFAULT if acc_limit is None else float(acc_limit)
    if not (math.isfinite(acc) and acc > 0):
        raise InputError(f"{{option}} must be a positive acceleration, got {acc_limit!r}", option="acc_limit")
    arm = resolve_robot(str(name_or_urdf), tip_link, acc)
    length, radius = default_tool(arm) if tool is None else (float(tool[0]), float(tool[1]))
    if not all(math.isfinite(x) and 0 <= x <= 2.0 for x in (length, radius)):
        raise InputError(f"{{option}} must be a length and a radius within 0..2 m, got {tool!r}", option="tool")
    return arm.with_tool(length, radius)


def _reach(model: Any, collision: str, robot_speed: tuple[float, float], input_mps2: tuple[float, float],
           hand_speed: tuple[float, float] = (0.0, 0.0), horizon_s: float | None = None, dt_s: float | None = None):
    """Bounds on the contact force [N] over every time interval of the horizon (``nmrf reach``).

    Parameters
    ----------
    model : str, path or ModelFile
        The model file (``load_model``) or a name/path for it.
    collision : {"unconstrained", "constrained"}
        Which section.
    robot_speed, hand_speed : (float, float)
        Velocity ranges at contact [m/s] (hand: unconstrained only).
    input_mps2 : (float, float)
        Range of the input u of eq. 9 [m/s²]; any signal within it.
    horizon_s, dt_s : float, optional
        Horizon [s] (default: the model's) and time step [s] of the reported intervals.

    Returns
    -------
    ForceBounds
        ``lo``, ``hi`` per interval [N] and ``f_tra``, ``f_qs`` [N].
    """
    from nmrf.conventions import STEP_S
    from nmrf.reach import ReachProblem, solve
    from nmrf.sets import Interval

    from .models import modelfile
    mf = model if hasattr(model, "section") else modelfile.load(model)
    m = mf.section(collision)
    vr = Interval(robot_speed[0], robot_speed[1], "robot_speed")
    u = Interval(input_mps2[0], input_mps2[1], "input_mps2")
    vh = Interval(hand_speed[0], hand_speed[1], "hand_speed") if collision == "unconstrained" else None
    horizon = m.horizon_s if horizon_s is None else float(horizon_s)
    problem = ReachProblem(m.system(), m.initial_set(vr, vh), u, m.W, m.V_over(vr, vh), horizon,
                           STEP_S if dt_s is None else float(dt_s))
    return solve(problem)


def identify(cases: Any, kind: str | None = None, *, coverage: float | None = 0.95, speed_term: bool = True,
             folds: int = 5, seed: int = 0, contact: str | None = None, calibration: str | None = None,
             parallel: bool = False):
    """Reachset-conformant identification of m_h, d_h, k_h, W and V (paper eq. 12; ``nmrf identify``).

    Parameters
    ----------
    cases : path or list of paths
        Case files written by ``nmrf ingest`` (Parquet).
    kind : str, optional
        ``"unconstrained"`` or ``"constrained"``; default: every kind in the files.
    coverage : float or None
        Calibrate the sets so that a new collision conforms with this probability (split
        conformal); None or 0: the paper's plain fit.
    calibration : str, optional
        ``"cross-fit"`` or ``"split"`` (``--calibration``); default ``nmrf.conventions.CALIBRATION_DEFAULT``,
        as ``nmrf identify``.
    speed_term : bool
        Let V grow with the closing speed at contact.
    contact : str, optional
        ``"zener"`` (standard linear solid, the force starts at 0) or ``"kelvin"`` (the paper's
        spring ‖ damper); default ``nmrf.conventions.CONTACT_DEFAULT``, as ``nmrf identify``.
    folds, seed : int
        Cross-validation folds (0: none) and the random seed.
    parallel : bool
        Fit the two kinds at once in two new processes, as ``nmrf identify`` does on a machine with
        two cores (the same result). Off by default: the processes are started by "spawn", which
        re-imports the calling script, so a script needs its ``if __name__ == "__main__":`` guard.

    Returns
    -------
    ModelFile
        The identified sections (with their fit records and validity domains).
    """
    from pathlib import Path

    from .models.modelfile import ModelFile
    from .pipeline.stages.cases import read_cases
    from .conventions import CALIBRATION_DEFAULT, CONTACT_DEFAULT
    from .pipeline.stages.identify import ConformantIdentification, fit_kinds
    paths = [Path(cases)] if isinstance(cases, (str, Path)) else [Path(p) for p in cases]
    sets = read_cases(paths, kind)
    jobs = {k: (ConformantIdentification(k, seed=seed, folds=folds if folds >= 2 else 0, coverage=coverage or None,
                                         speed_term=speed_term, contact=contact or CONTACT_DEFAULT,
                                         calibration=calibration or CALIBRATION_DEFAULT), cs)
            for k, cs in sets.items()}
    ests = fit_kinds(jobs, parallel=None if parallel else False)   # None: side by side if there are cores
    fitted = {k: (ests[k], cs) for k, cs in sets.items()}
    robot = next(iter(sets.values())).robot
    return ModelFile(robot, fitted["unconstrained"][0].model_ if "unconstrained" in fitted else None,
                     fitted["constrained"][0].model_ if "constrained" in fitted else None,
                     fit={k: e.fit_record(cs) for k, (e, cs) in fitted.items()},
                     validity={k: e.validity_ for k, (e, _) in fitted.items()})


def conform(model: Any, cases: Any, kind: str | None = None) -> dict:
    """Reachset conformance of measured cases (``nmrf conform-check`` without the report).

    Parameters
    ----------
    model : str, path or ModelFile
        The model file (``load_model``) or a name/path for it.
    cases : path or list of paths
        Case files written by ``nmrf ingest``.
    kind : str, optional
        Only this kind.

    Returns
    -------
    dict
        Per kind, a ``Conformance`` (``conformant`` per case, ``max_violation_N``, the bounds).
    """
    from pathlib import Path

    from .models import modelfile
    from .pipeline.stages import conformance
    from .pipeline.stages.cases import read_cases
    mf = model if hasattr(model, "section") else modelfile.load(model)
    paths = [Path(cases)] if isinstance(cases, (str, Path)) else [Path(p) for p in cases]
    return {k: conformance.check(mf.section(k), cs) for k, cs in read_cases(paths, kind).items()}
