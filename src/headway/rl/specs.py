"""Command-line controller specs -> controllers, of every kind (:func:`controller_from_spec`)."""

from __future__ import annotations

from pathlib import Path

from headway.control.controllers import (
    BaseController,
    ConstantController,
    FeedbackController,
    MaximumController,
    MinimumController,
    ScheduleController,
    UniformController,
)
from headway.core.arrays.params import Params, as_params
from headway.core.scenarios.scenario import Scenario
from headway.rl.policy import LearnedController, run_model_file

__all__ = ["SPEC_HELP", "controller_from_spec"]

SPEC_HELP = ("uniform, minimum, maximum, a number of metres (every link), "
             "constant:<metres>,<metres>,... (one per link), constant:<link>=<metres>,... (named "
             "links; the others keep the human headway), best-global, best-constant, "
             "feedback[:<gain>[,<threshold>]], a schedule CSV or an SB3 model.zip")
#: Specs that need an optimisation on the scenario (or ``from_dir``, a ``headway optimize``
#: folder), and the file of that folder they read.
_OPTIMISED = {"best-global": "best_global.csv", "best-constant": "best_constant.csv"}


def controller_from_spec(spec: str, scenario: Scenario | Params | None = None,
                         from_dir: Path | str | None = None) -> BaseController:
    """Parse a command-line controller spec.

    Specs: ``uniform``; ``minimum`` (``min``); ``maximum`` (``max``); ``constant:<m>`` or a bare
    number of metres (all links); ``constant:<m1>,<m2>,...`` (one per link);
    ``constant:<link>=<m>,...`` (named links, the others at the human headway); ``best-global``
    (the best single headway for all controllable links,
    :class:`headway.control.best_global.GlobalHeadwayOptimizer`) and ``best-constant`` (the best
    constant per link, :class:`headway.control.optimize.ConstantOptimizer`): searched on
    ``scenario``, or read from ``from_dir`` (a ``headway optimize`` folder: its
    ``best_global.csv`` / ``best_constant.csv``); ``feedback``, ``feedback:<K>`` or
    ``feedback:<K>,<r0>`` (:class:`headway.control.controllers.FeedbackController`); a path to a
    schedule CSV (``*.csv``); a path to an SB3 model (``*.zip``, or a run folder: its
    ``best_model.zip``, else its ``model.zip``; central or shared policy).

    With ``scenario`` given, the controller is checked against it (link count, CSV contents,
    model observation size) so that errors show before any simulation. Raises ValueError (with a
    one-line message) on a bad spec.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"controller spec must be {SPEC_HELP}")
    text = spec.strip()
    key = text.lower()
    ctrl: BaseController
    if key in _OPTIMISED:
        ctrl = _optimised(key, scenario, from_dir)
    elif key == "feedback" or key.startswith("feedback:"):
        ctrl = _feedback(text)
    elif key == "uniform":
        ctrl = UniformController()
    elif key in ("minimum", "min"):
        ctrl = MinimumController()
    elif key in ("maximum", "max"):
        ctrl = MaximumController()
    elif key.startswith("constant:") or _is_number(text):
        body = text.split(":", 1)[1] if key.startswith("constant:") else text
        ctrl = ConstantController(_constant_values(spec, body), name=text)
    else:
        path = Path(text)
        if path.suffix.lower() == ".zip" or path.is_dir():
            if not run_model_file(path).is_file():
                raise ValueError(f"controller {spec!r}: model file not found")
            ctrl = LearnedController(path, name=text if not path.is_dir() else None)
        elif path.suffix.lower() == ".csv" or path.is_file():
            if not path.is_file():
                raise ValueError(f"controller {spec!r}: schedule file not found")
            ctrl = ScheduleController(path, name=text)
        else:
            raise ValueError(f"controller {spec!r}: expected {SPEC_HELP}")
    if scenario is not None:
        ctrl.reset(as_params(scenario), 1)
    return ctrl


def _constant_values(spec: str, body: str) -> float | list[float] | dict[str, float]:
    """The values of ``constant:<body>``: one number, one per link, or ``link=metres`` pairs."""
    items = [v.strip() for v in body.split(",")]
    bad = ValueError(f"controller {spec!r}: constant:<metres>[,<metres>...] or "
                     "constant:<link>=<metres>[,...] needs numbers")
    if not any("=" in v for v in items):
        try:
            values = [float(v) for v in items]
        except ValueError:
            raise bad from None
        return values if len(values) > 1 else values[0]
    named: dict[str, float] = {}
    for item in items:
        link, _, value = item.partition("=")
        try:
            named_value = float(value)
        except ValueError:
            raise bad from None
        if not link.strip():
            raise bad
        if link.strip() in named:
            raise ValueError(f"controller {spec!r}: link {link.strip()!r} is named twice")
        named[link.strip()] = named_value
    return named


def _feedback(text: str) -> FeedbackController:
    body = text.split(":", 1)[1] if ":" in text else ""
    try:
        values = [float(v) for v in body.split(",")] if body else []
    except ValueError:
        raise ValueError(f"controller {text!r}: feedback:<gain>[,<threshold>] needs numbers"
                         ) from None
    if len(values) > 2:
        raise ValueError(f"controller {text!r}: feedback takes at most a gain and a threshold")
    ctrl = FeedbackController()
    if values:
        ctrl = FeedbackController(values[0], values[1] if len(values) > 1 else ctrl.threshold)
    return ctrl


def _optimised(key: str, scenario: Scenario | Params | None,
               from_dir: Path | str | None) -> BaseController:
    """``best-global`` / ``best-constant``: read from a ``headway optimize`` folder, or searched
    on the scenario."""
    if from_dir is not None:
        folder = Path(from_dir)
        path = folder / _OPTIMISED[key]
        if not path.is_file():
            raise ValueError(f"--from {folder}: no {_OPTIMISED[key]} (written by headway optimize)")
        return ScheduleController(path, name=f"{key} ({folder})")
    if scenario is None:
        raise ValueError(f"controller {key!r} needs the scenario to search on (or --from DIR)")
    params = as_params(scenario)
    if key == "best-global":
        from headway.control.best_global import GlobalHeadwayOptimizer

        res = GlobalHeadwayOptimizer().optimize(params)
        return ConstantController(res.constant_m, name=f"best-global ({res.common_headway_m:.3g} m)")
    from headway.control.optimize import ConstantOptimizer

    res = ConstantOptimizer().optimize(params)
    return ConstantController(res.constant_m, name="best-constant")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True

