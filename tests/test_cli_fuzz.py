"""Property test of the command line: no input ever ends in a traceback.

Inputs are random mutations of the built-in ``paper-simulation`` scenario (random keys set
to random values of random types, keys deleted, unknown keys added, whole tables replaced,
broken TOML and bytes that are not UTF-8) and random ``--set key=value`` strings. Each goes
through :func:`palpate.cli.main` as a user would type it. A run that would be valid is cut
to a few control samples (``task.duration`` and ``settle_time_s`` overridden at the end),
so the loop, the metrics and the output files run as well, quickly.

The properties: :func:`~palpate.cli.main` returns (never raises), with exit code 0, 2, 3 or 4;
nothing prints a traceback; a 2 prints exactly one line ``palpate: error: ...`` that starts
with the scenario file, a scenario field or an option, and raised no warning (which would
print more lines); a 0, 3 or 4 wrote ``metrics.json``. 2,000 examples in all (about 30 s with
a warm numba cache); ``--hypothesis-show-statistics`` shows how many reached each exit code.

The MuJoCo plant is left out of the value pool (``plant.type`` is never ``"mujoco"``): its
loop is being rewritten. Its knobs (``plant.mujoco.*``) are still mutated, and validated.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import tempfile
import tomllib
import warnings
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from palpate.cli import main
from palpate.errors import InputError
from palpate.scenarios import load_scenario
from palpate.scenarios.schema import Scenario

BASE_NAME = "paper-simulation"
BASE: dict[str, Any] = tomllib.loads(
    (resources.files("palpate.scenarios") / "builtin" / f"{BASE_NAME}.toml").read_text())

FIELDS = tuple(Scenario.model_fields)
"""Top-level scenario fields: an error message must name one of them (or the file)."""

SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                          HealthCheck.data_too_large])


def _paths(node: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for key, value in node.items():
        out.append((*prefix, key))
        if isinstance(value, dict):
            out += _paths(value, (*prefix, key))
    return out


def _get(raw: dict[str, Any], path: tuple[str, ...]) -> Any:
    node: Any = raw
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _set(raw: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    node = raw
    for key in path[:-1]:
        if not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    if value is None:
        node.pop(path[-1], None)
    else:
        node[path[-1]] = value


# keys of the schema the base file does not set (so mutations reach them too)
EXTRA_KEYS = [tuple(k.split(".")) for k in (
    "robot.urdf", "robot.tip_frame", "robot.task", "surface.side", "surface.plane",
    "surface.normal", "surface.point", "surface.axis", "surface.text", "surface.variables",
    "task.start_hint", "task.start_distance", "task.initial_normal", "task.rows.x.center",
    "task.rows.x.radius",
    "task.rows.rz.segments", "task.rows.z.type", "controller.estimator",
    "controller.signed_force", "controller.free_motion", "plant.baumgarte", "plant.project",
    "plant.on_separation", "plant.saturate", "plant.max_saturation_s", "plant.drive",
    "plant.mujoco",
    "plant.mujoco.friction", "plant.mujoco.stiffness", "plant.mujoco.damping_ratio",
    "plant.mujoco.joint_coulomb", "plant.mujoco.joint_viscous", "plant.mujoco.timestep",
    "sensor.resolution", "sensor.noise_std", "sensor.delay", "sensor.adapter",
    "model_error.scale", "model_error", "faults", "supervisor.max_force_N",
    "supervisor.watchdog_s", "supervisor.stop_damping", "supervisor.joint_limit_margin_rad",
    "supervisor.stuck_steps")]
KNOWN_KEYS = sorted(set(_paths(BASE)) | set(EXTRA_KEYS))
LEAF_KEYS = [p for p in sorted(_paths(BASE)) if not isinstance(_get(BASE, p), dict)]

# every Literal of the schema but "mujoco" (see the module docstring), names, row names
WORDS = ["rigid", "stop", "free", "projected", "lowpass", "identity", "openhaptics", "direct",
         "franka", "hold",
         "dropout", "nan", "stuck", "spike", "jitter", "external_pull", "quintic", "solved",
         "normal", "circle_cos", "circle_sin", "plane", "circle",
         "cylinder", "sphere", "sine_wave", "expression", "outside", "inside", "xy", "yz",
         "xz", "x", "y", "z", "rz", "crs-a465-planar", "geomagic-touch", "tip", "", " "]

EXPRESSION_TOKENS = ["x", "y", "z", "0.15", "0.01", "2", "9", "1e30", "1e-300", "pi", "+",
                     "-", "*", "/", "**", "^", "(", ")", "sin(", "cos(", "exp(", "log(",
                     "sqrt(", "abs(", "tan("]

identifiers = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,8}", fullmatch=True)

numbers = st.one_of(
    st.integers(-3, 3),
    st.integers(-(2**80), 2**80),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-2.0, 2.0),
    st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 1e-9, 1e-6, 1e-4, 1e-3, 0.5, 1.0, 2.0, 25.0,
                     1e6, 1e12, 1e300, 1.7976931348623157e308, -1.0, -50.0,
                     10**6, 10**18, 2**63 - 1, 2**64]),
)
expressions = st.one_of(
    st.sampled_from(["(x-0.15)**2 + y**2 - 0.01", "sqrt((x-0.15)**2 + y**2) - 0.1",
                     "x**1e30 - y", "9**9**9", "log(-1) + x", "x/0", "((x-0.15)**2 + y**2 "
                     "- 0.01)*1e300"]),
    st.lists(st.sampled_from(EXPRESSION_TOKENS), max_size=10).map(" ".join),
)
scalars = st.one_of(numbers, st.booleans(), st.sampled_from(WORDS), st.text(max_size=12),
                    expressions)
small_vectors = st.lists(st.sampled_from([0, 1, -1, 0.0, 1.0, -1.0, 0.1, 0.09, 0.15, 1e-7]),
                         min_size=1, max_size=4)
values = st.one_of(
    st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                 | st.dictionaries(identifiers, inner, max_size=3), max_leaves=10),
    small_vectors,
)


@st.composite
def near(draw, value: Any) -> Any:
    """A value close to ``value`` (same shape, perturbed), to get past the type checks."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int | float):
        how = draw(st.sampled_from(["scale"] * 4 + ["negate", "zero", "int", "number"]))
        if how == "scale":
            return value * draw(st.sampled_from([1e-12, 1e-3, 0.1, 0.5, 0.9, 1.1, 1.5, 2.0,
                                                 10.0, 1e3, 1e9]))
        if how == "negate":
            return -value
        if how == "zero":
            return 0 if isinstance(value, int) else 0.0
        if how == "int":
            return draw(st.integers(-(2**70), 2**70))
        return draw(numbers)
    if isinstance(value, list):
        how = draw(st.sampled_from(["element", "shorter", "longer", "empty"]))
        if how == "element" and value:
            i = draw(st.integers(0, len(value) - 1))
            return [*value[:i], draw(near(value[i])), *value[i + 1:]]
        if how == "shorter" and value:
            return value[:-1]
        if how == "longer":
            return [*value, value[-1] if value else draw(numbers)]
        return []
    if isinstance(value, str):
        return draw(st.sampled_from(WORDS))
    if isinstance(value, dict) and value:
        key = draw(st.sampled_from(sorted(value)))
        return {**value, key: draw(near(value[key]))}
    return draw(values)


SURFACES = st.one_of(
    st.builds(lambda r, s: {"type": "circle", "center": [0.15, 0.0], "radius": r, "side": s},
              st.sampled_from([0.1, 0.05, 1e-9, 0.0, -0.1, 1e6]),
              st.sampled_from(["outside", "inside", "left"])),
    st.builds(lambda t: {"type": "expression", "text": t}, expressions),
    st.builds(lambda n: {"type": "plane", "normal": n, "point": [0.0, 0.09, 0.0]},
              st.lists(numbers, min_size=2, max_size=4)),
    st.builds(lambda r: {"type": "sphere", "center": [0.15, 0.0, 0.0], "radius": r}, numbers),
    st.builds(lambda k: {"type": "sine_wave", "origin": [0, 0.09, 0], "up": [0, 1, 0],
                         "wave_vector": k, "amplitude": 0.001},
              st.lists(numbers, min_size=3, max_size=3)),
    st.builds(lambda a: {"type": "cylinder", "center": [0.15, 0, 0], "axis": a, "radius": 0.1},
              st.lists(numbers, min_size=3, max_size=3)),
)


@st.composite
def mutated(draw) -> dict[str, Any]:
    """``paper-simulation`` with 1 to 4 random changes."""
    raw = json.loads(json.dumps(BASE))
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 2, 3, 4]))):
        how = draw(st.sampled_from(["near"] * 5 + ["value"] * 2 + ["delete", "extra",
                                                                    "surface"]))
        path = draw(st.sampled_from(KNOWN_KEYS))
        if how == "near":
            _set(raw, path, draw(near(_get(raw, path))))
        elif how == "value":
            _set(raw, path, draw(values))
        elif how == "delete":
            _set(raw, path, None)
        elif how == "extra":
            _set(raw, (*path[:-1], draw(identifiers)), draw(values))
        else:
            raw["surface"] = draw(SURFACES)
    return raw


@st.composite
def scenario_bytes(draw) -> bytes:
    """A mutated scenario as TOML, sometimes broken (bad syntax, not UTF-8)."""
    text = tomli_w.dumps(draw(mutated()))
    how = draw(st.sampled_from(["ok"] * 6 + ["insert", "cut", "duplicate", "bytes"]))
    data = text.encode()
    if how == "insert":
        at = draw(st.integers(0, len(text)))
        data = (text[:at] + draw(st.text(min_size=1, max_size=5)) + text[at:]).encode()
    elif how == "cut":
        data = text[:draw(st.integers(0, len(text)))].encode()
    elif how == "duplicate":
        lines = text.splitlines(keepends=True)
        i = draw(st.integers(0, len(lines) - 1))
        data = "".join([*lines[:i + 1], lines[i], *lines[i + 1:]]).encode()
    elif how == "bytes":
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.binary(min_size=1, max_size=4)) + data[at:]
    return data


def _toml_inline(value: Any) -> str:
    """``value`` as an inline TOML value (the right-hand side of ``--set key=...``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_inline(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_inline(v)}" for k, v in value.items()) + "}"


@st.composite
def override(draw) -> str:
    """One ``--set`` argument: a known or random key, a typed or raw value (or no ``=``)."""
    how = draw(st.sampled_from(["near"] * 4 + ["value"] * 2 + ["raw", "junk"]))
    if how == "junk":
        return draw(st.text(max_size=15))
    path = draw(st.one_of(st.sampled_from(KNOWN_KEYS), st.lists(identifiers, min_size=1,
                                                                  max_size=3).map(tuple)))
    key = ".".join(path)
    if how == "raw":
        return f"{key}={draw(st.text(max_size=15))}"
    value = draw(near(_get(BASE, path))) if how == "near" else draw(values)
    return f"{key}={_toml_inline(value)}"


@st.composite
def near_override(draw) -> str:
    """``--set`` of a key of the base scenario to a value close to its own (runs often)."""
    path = draw(st.sampled_from(LEAF_KEYS))
    return f"{'.'.join(path)}={_toml_inline(draw(near(_get(BASE, path))))}"


def _names_a_field_or_the_file(message: str, origin: str) -> bool:
    """The message starts with the scenario file (or name), a scenario field or an option."""
    words = "|".join(re.escape(f) for f in (*FIELDS, "scenario", "--set", "--out"))
    return message.startswith(origin) or re.match(rf"({words})\b", message) is not None


def _check(scenario: str, sets: list[str], out_root: Path, data: st.DataObject) -> None:
    """Run the CLI as a user would and check the properties of the module docstring."""
    try:
        sc = load_scenario(scenario, sets)
    except InputError:
        sc = None
    if sc is not None:  # valid: cut the run to a few samples, settle inside it
        k = data.draw(st.integers(1, 4), label="samples")
        T = sc.controller.T
        settle = data.draw(st.sampled_from([0.0, (k - 1) * T]), label="settle")
        sets = [*sets, f"task.duration={k * T!r}", f"settle_time_s={settle!r}"]
    out = Path(tempfile.mkdtemp(dir=out_root)) / "out"
    stdout, stderr = io.StringIO(), io.StringIO()
    argv = ["run", scenario, "--no-figures", "--out", str(out), *(f"--set={s}" for s in sets)]
    with (contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr),
          warnings.catch_warnings(record=True) as caught):
        warnings.simplefilter("always")
        code = main(argv)
    err = stderr.getvalue()
    event(f"exit code {code}")  # shown by --hypothesis-show-statistics
    assert code in (0, 2, 3, 4), (code, err)
    assert "Traceback" not in err, err
    if code == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("palpate: error: "), err
        assert _names_a_field_or_the_file(lines[0].removeprefix("palpate: error: "),
                                          scenario), err
        # a warning would print more lines on a terminal
        assert not caught, [str(w.message) for w in caught]
    else:
        assert (out / "metrics.json").is_file(), (code, err, stdout.getvalue())


@pytest.fixture(scope="module")
def out_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@settings(SETTINGS, max_examples=900)
@given(data=st.data(), text=scenario_bytes(),
       sets=st.lists(override(), max_size=2),
       where=st.sampled_from(["file"] * 18 + ["missing", "directory"]))
def test_mutated_scenario_files_never_end_in_a_traceback(out_root, data, text, sets, where):
    folder = Path(tempfile.mkdtemp(dir=out_root))
    path = folder / "scenario.toml"
    if where == "file":
        path.write_bytes(text)
    elif where == "directory":
        path.mkdir()
    _check(str(path), sets, out_root, data)


@settings(SETTINGS, max_examples=700)
@given(data=st.data(), sets=st.lists(override(), min_size=1, max_size=4))
def test_random_overrides_never_end_in_a_traceback(out_root, data, sets):
    _check(BASE_NAME, sets, out_root, data)


@settings(SETTINGS, max_examples=400)
@given(data=st.data(), sets=st.lists(near_override(), min_size=1, max_size=3))
def test_near_valid_overrides_never_end_in_a_traceback(out_root, data, sets):
    """Small changes of the base's own values: most of these get past the schema into the
    build, the loop, the metrics and the output files."""
    _check(BASE_NAME, sets, out_root, data)
