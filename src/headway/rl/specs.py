"""Command-line controller specs -> controllers, of every kind (:func:`controller_from_spec`)."""

from __future__ import annotations

from pathlib import Path

from headway.control.controllers import (
    BaseController,
    ConstantController,
    MaximumController,
    MinimumController,
    ScheduleController,
    UniformController,
)
from headway.core.params import Params, as_params
from headway.core.scenario import Scenario
from headway.rl.policy import LearnedController

__all__ = ["SPEC_HELP", "controller_from_spec"]

SPEC_HELP = ("uniform, minimum, maximum, constant:<metres>[,<metres>...], a number of metres, "
             "a schedule CSV or an SB3 model.zip")


def controller_from_spec(spec: str, scenario: Scenario | Params | None = None) -> BaseController:
    """Parse a command-line controller spec.

    Specs: ``uniform``; ``minimum`` (``min``); ``maximum`` (``max``); ``constant:<m>`` or a bare
    number of metres (all links); ``constant:<m1>,<m2>,...`` (one per link); a path to a schedule
    CSV (``*.csv``); a path to an SB3 model (``*.zip``, or a folder holding ``model.zip``).

    With ``scenario`` given, the controller is checked against it (link count, CSV contents,
    model observation size) so that errors show before any simulation. Raises ValueError (with a
    one-line message) on a bad spec.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"controller spec must be {SPEC_HELP}")
    text = spec.strip()
    key = text.lower()
    ctrl: BaseController
    if key == "uniform":
        ctrl = UniformController()
    elif key in ("minimum", "min"):
        ctrl = MinimumController()
    elif key in ("maximum", "max"):
        ctrl = MaximumController()
    elif key.startswith("constant:") or _is_number(text):
        body = text.split(":", 1)[1] if key.startswith("constant:") else text
        try:
            values = [float(v) for v in body.split(",")]
        except ValueError:
            raise ValueError(f"controller {spec!r}: constant:<metres> needs numbers") from None
        ctrl = ConstantController(values if len(values) > 1 else values[0], name=text)
    else:
        path = Path(text)
        if path.suffix.lower() == ".zip" or path.is_dir():
            if not (path / "model.zip" if path.is_dir() else path).is_file():
                raise ValueError(f"controller {spec!r}: model file not found")
            ctrl = LearnedController(path, name=text)
        elif path.suffix.lower() == ".csv" or path.is_file():
            if not path.is_file():
                raise ValueError(f"controller {spec!r}: schedule file not found")
            ctrl = ScheduleController(path, name=text)
        else:
            raise ValueError(f"controller {spec!r}: expected {SPEC_HELP}")
    if scenario is not None:
        ctrl.reset(as_params(scenario), 1)
    return ctrl


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True

