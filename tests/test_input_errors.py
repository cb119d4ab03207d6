"""User mistakes are InputError (one line naming the field and the allowed range, exit 2);
anything else is a bug and keeps its traceback."""

from __future__ import annotations

import pytest

from palpate import cli
from palpate.errors import InputError
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.scenarios.schema import MAX_OBSERVER_ORDER, MAX_SAMPLES, MAX_SEED, MAX_SUBSTEPS
from palpate.surfaces import Circle, Cylinder, Expression, SineWave, from_spec

SHORT = ["task.duration=0.003", "settle_time_s=0.0"]


def test_input_error_is_a_value_error():
    # documented choice (palpate.errors): pydantic validators and ValueError handlers
    assert issubclass(InputError, ValueError)


# --- the schema ----------------------------------------------------------------------------
@pytest.mark.parametrize(("override", "text"), [
    ("controller.T=inf", r"controller\.T: Input should be a finite number"),
    ("controller.T=nan", r"controller\.T: Input should be a finite number"),
    ("task.duration=-inf", r"task\.duration: Input should be a finite number"),
    ("controller.Kp=[4000.0, nan, 200.0]", r"controller\.Kp\.1: .*finite"),
    ("task.force=[[0.0, 25.0, 10.0, inf]]", r"task\.force\.0\.3: .*finite"),
    ("surface.radius=nan", r"surface\.radius: Input should be a finite number \(surface type"),
    ("task.duration=1e12", r"task\.duration / controller\.T = .*allowed: 1 to 1e\+08 samples"),
    ("task.duration=1e308", r"task\.duration / controller\.T = .* = inf samples; allowed"),
    ("controller.T=1e-300", r"task\.duration / controller\.T .* allowed: 1 to 1e\+08"),
    ("task.duration=0.0105", r"task\.duration = 0\.0105 s must be a whole number"),
    ("controller.T=100.0", r"task\.duration = 25\.0 s must be a whole number \(>= 1\)"),
    ("task.duration=2.0", r"settle_time_s = 2\.0 s leaves no sample .*allowed: 0 to 1\.999 s"),
    ("settle_time_s=30.0", r"settle_time_s = 30\.0 s .*allowed: 0 to 24\.999 s"),
    ("observer.p=1000000", rf"observer\.p: Input should be less than or equal to "
                           rf"{MAX_OBSERVER_ORDER}"),
    ("plant.substeps=1000000000", rf"plant\.substeps: .* less than or equal to {MAX_SUBSTEPS}"),
    ("sensor.noise_std=-1e-3", r"sensor\.noise_std: Input should be greater than or equal to 0"),
    ("sensor.resolution=[0.0, -1.0, 0.0]", r"sensor\.resolution\.1: .*greater than or equal"),
    ("plant.mujoco.joint_coulomb=[0.0, -0.1, 0.0]", r"plant\.mujoco\.joint_coulomb\.1: "),
    ("plant.mujoco.joint_viscous=[inf, 0.0, 0.0]", r"plant\.mujoco\.joint_viscous\.0: "),
    ("plant.friction=-0.1", r"plant\.friction: Input should be greater than or equal to 0"),
    ("plant.friction=nan", r"plant\.friction: Input should be a finite number"),
    ("plant.mujoco.noslip_iterations=2000", r"plant\.mujoco\.noslip_iterations: .* less than"),
    ("seed=18446744073709551616", r"seed: Input should be less than or equal to "
                                  r"9223372036854775807"),
    ("seed=-1", r"seed: Input should be greater than or equal to 0"),
    ("surface.side=[1]", r"surface\.side: Input should be 'outside' or 'inside'"),
    ("surface.type=['circle']", r"surface: 'type' must be one of plane, circle"),
    ("task.start_distance=-0.01", r"task\.start_distance: Input should be greater than or "
                                  r"equal to 0"),
    ("task.start_distance=nan", r"task\.start_distance: Input should be a finite number"),
    ('plant.on_separation="bounce"', r"plant\.on_separation: Input should be 'stop' or 'free'"),
])
def test_schema_rejects_with_field_and_range(override, text):
    with pytest.raises(InputError, match=text) as info:
        load_scenario("paper-simulation", [override])
    assert "\n" not in str(info.value) and str(info.value).startswith("paper-simulation: ")


def test_mujoco_steps_per_sample_are_bounded():
    with pytest.raises(InputError, match=rf"plant\.mujoco\.timestep = .* allowed: 1 to "
                                         rf"{MAX_SUBSTEPS}"):
        load_scenario("paper-experiment", ["plant.mujoco.timestep=1e-9"])
    # the knob of a plant that is not used is only checked for its own range
    load_scenario("paper-simulation", ["plant.mujoco.timestep=1e-9"])


def test_the_bounds_themselves_are_allowed():
    sc = load_scenario("paper-simulation", [f"task.duration={MAX_SAMPLES * 1e-3}",
                                            f"observer.p={MAX_OBSERVER_ORDER}",
                                            f"plant.substeps={MAX_SUBSTEPS}",
                                            f"seed={MAX_SEED}",
                                            "task.duration=2.001"])
    assert sc.n_samples == 2001 and sc.settle_time_s == 2.0
    big = load_scenario("paper-simulation", [f"task.duration={MAX_SAMPLES * 1e-3}"])
    assert big.n_samples == MAX_SAMPLES


# --- build (needs the robot and the surface) ------------------------------------------------
@pytest.mark.parametrize(("overrides", "text"), [
    (["task.initial_normal=[0.0, 0.0, 1.0]"],
     r"task\.initial_normal: the initial normal estimate .* no component on the solved row y"),
    (['task.initial_normal_plane=["x", "x"]'],
     r"task\.initial_normal_plane must name two different task coordinates"),
    (['surface={type = "expression", text = "((x-0.15)**2 + y**2 - 0.01)*1e300"}'],
     r"surface: at the start pose .* is not finite or zero"),
    (['surface={type = "plane", normal = [0, 0, 1], point = [0, 0, 0]}'],
     r"surface: at the start pose .* normal has a component in the task coordinates"),
    (['surface={type = "expression", text = "log(-1) + x"}'],
     r"surface: expression: constant subexpression .* not a finite real"),
    (['surface={type = "circle", center = [0.15, 0.0], radius = 1e300}'],
     r"task\.start = .*: inverse kinematics"),
    (['robot.name="geomagic-touch"'], r"task\.start = .*: inverse kinematics"),
    (['robot.urdf="no-such-file.urdf"'], r"robot\.urdf: path: URDF file"),
    (['robot.name="puma"'], r"robot\.name: unknown robot 'puma'"),
    (["task.start_distance=5.0"], r"task\.start_distance = 5\.0 m: inverse kinematics: .* out "
                                  r"of reach"),
    # a start inside the surface stays an error, off the surface or not
    (["task.project_start=false", "task.start=[0.1934, 0.089, -1.5707963267948966]",
      "task.start_distance=0.01"], r"task\.start is -9\.820e-04 m off the surface \(allowed: "
                                   r"1e-06 m\); set task\.project_start"),
])
def test_build_rejects_with_the_field(overrides, text):
    with pytest.raises(InputError, match=text) as info:
        build(load_scenario("paper-simulation", [*SHORT, *overrides]))
    assert "\n" not in str(info.value)


# --- the surfaces raise InputError for their users' mistakes ---------------------------------
@pytest.mark.parametrize(("factory", "text"), [
    (lambda: from_spec({"type": ["circle"]}), "'type' must be one of"),
    (lambda: from_spec({"type": "circle", "center": [0, 0], "radius": 1, "bogus": 1}),
     "unknown key"),
    (lambda: Circle((0, 0), 1.0, plane=["xy"]), "^plane: "),
    (lambda: Cylinder((0, 0, 0), (0, 0, 1), 0.1, side={"a": 1}), "^side: "),
    (lambda: Circle((0, 0), 10**400), "^radius: expected a finite number"),
    (lambda: SineWave((0, 0, 0), (0, 1, 0), (0, 1e-300, 0), 0.01),
     "^wave_vector: must be perpendicular"),
    (lambda: Expression("x +"), "^expression: "),
    (lambda: Expression("x", variables=5), "^variables: "),
    (lambda: Expression("9**9**9"), "constant power .* out of range"),
    (lambda: Expression("(2**1000)**1000"), "constant power .* out of range"),
    (lambda: Expression("x + sqrt(-1)").params, "not a finite real"),
    (lambda: Expression("x + 2**4000").params, r"not a finite real"),
    (lambda: Expression("x**2").check_contact_point((0.0, 0.0, 0.0)), "gradient vanishes"),
    (lambda: Expression("z - log(x)").evaluate((-1.0, 0.0, 0.0)), "not finite"),
])
def test_surface_mistakes_are_input_errors(factory, text):
    with pytest.raises(InputError, match=text) as info:
        factory()
    assert len(str(info.value)) < 500


def test_huge_integer_exponent_compiles_to_a_float_power():
    phi = Expression("x**1e30 - y")
    assert phi.params.code.dtype.name == "int64"
    assert phi.value((0.5, 0.25, 0.0)) == pytest.approx(-0.25, abs=1e-12)  # 0.5**1e30 = 0


# --- the command line ------------------------------------------------------------------------
def _run(capsys, *argv):
    code = cli.main(["run", *argv])
    return code, capsys.readouterr().err


def test_cli_input_error_is_one_line_exit_2(capsys, tmp_path):
    code, err = _run(capsys, "paper-simulation", "--out", str(tmp_path / "o"),
                     "--set", "task.duration=1e12")
    assert code == cli.EXIT_USAGE
    assert err.startswith("palpate: error: paper-simulation: task.duration / controller.T")
    assert len(err.splitlines()) == 1


def test_cli_debug_reraises_input_errors(monkeypatch, tmp_path):
    monkeypatch.setenv("PALPATE_DEBUG", "1")
    with pytest.raises(InputError, match="settle_time_s"):
        cli.main(["run", "paper-simulation", "--out", str(tmp_path / "o"),
                  "--set", "task.duration=1.0"])


def test_cli_lets_a_bug_through_with_its_traceback(monkeypatch, tmp_path):
    """A plain ValueError is not the user's mistake: main does not turn it into exit 2."""
    import palpate.run

    def broken(sc, plant=None, parallel_compile=False, on_compile=None):
        raise ValueError("a bug")

    monkeypatch.setattr(palpate.run, "run_scenario", broken)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["run", "paper-simulation", "--out", str(tmp_path / "o")])


def test_cli_unreadable_scenario_files_and_bad_out(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'\xffname = "x"\n')
    code, err = _run(capsys, str(bad))
    assert code == 2 and err == f"palpate: error: {bad}: not valid TOML: not UTF-8 text (byte 0)\n"
    broken = tmp_path / "broken.toml"
    broken.write_text("[task\n")
    code, err = _run(capsys, str(broken))
    assert code == 2 and err.startswith(f"palpate: error: {broken}: not valid TOML: ")
    code, err = _run(capsys, str(tmp_path))
    assert code == 2 and "is neither a built-in" in err
    afile = tmp_path / "afile"
    afile.write_text("")
    code, err = _run(capsys, "paper-simulation", "--out", str(afile), *(
        a for s in SHORT for a in ("--set", s)))
    assert code == 2 and err == f"palpate: error: --out {str(afile)!r}: exists and is not a " \
                                "directory\n"


def test_a_closed_pipe_ends_quietly():
    """``palpate ... | head``: a reader that left is no error; no traceback, the shell's 141."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "palpate.cli", "robot", "info",
                             "crs-a465-planar"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # gone before the first line is written (the import takes longer)
    err = proc.stderr.read().decode()
    assert proc.wait() == 141
    assert "Traceback" not in err and "BrokenPipe" not in err


# --- outputs checked before the work -------------------------------------------------------
def _no_work(monkeypatch):
    """Every command's work replaced by a failure: an output check must come first."""
    import palpate.bench
    import palpate.compare
    import palpate.identify
    import palpate.run
    import palpate.sweep
    import palpate.sweep.backends

    def started(*args, **kwargs):
        raise AssertionError("the work started before the output was checked")

    for module, name in ((palpate.run, "run_scenario"), (palpate.identify, "identify"),
                         (palpate.compare, "run"), (palpate.bench, "run_bench"),
                         (palpate.sweep.backends, "run_tasks"), (palpate.sweep, "LocalPool")):
        monkeypatch.setattr(module, name, started)


@pytest.mark.parametrize(("argv", "option"), [
    (["run", "paper-simulation", "--out", "{blocked}/out"], "--out"),
    (["identify", "paper-simulation", "--out", "{blocked}/out"], "--out"),
    (["compare", "paper-simulation", "--out", "{blocked}/out"], "--out"),
    (["sweep", "{sweep}", "--out", "{blocked}/out"], "--out"),
    (["tune", "paper-experiment", "--out", "{blocked}/a/b"], "--out"),
    (["bench", "--json", "{blocked}/bench.json"], "--json"),
    (["bench", "--json", "{folder}"], "--json"),
])
def test_every_output_is_checked_before_the_work(argv, option, tmp_path, capsys, monkeypatch):
    # tests run as root, who may write anywhere: a path under a regular file is what no one
    # can create
    blocked = tmp_path / "file"
    blocked.write_text("")
    sweep = tmp_path / "s.toml"
    sweep.write_text('name = "s"\nbase = "paper-simulation"\nsamples = 1\n')
    _no_work(monkeypatch)
    fill = {"blocked": str(blocked), "sweep": str(sweep), "folder": str(tmp_path)}
    code = cli.main([a.format(**fill) for a in argv])
    err = capsys.readouterr().err
    assert code == cli.EXIT_USAGE
    assert err.startswith(f"palpate: error: {option} ") and "cannot write there" in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_the_output_checks_create_nothing(tmp_path):
    from palpate.commands import check_dir, check_file, free_dir

    deep = tmp_path / "a" / "b" / "c"
    assert check_dir(deep) == deep and check_file(deep / "x.json", "--json") == deep / "x.json"
    assert not (tmp_path / "a").exists()  # missing folders are fine, and left missing
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.json").write_text("{}")
    assert free_dir(tmp_path / "run") == tmp_path / "run-2"  # a used folder is kept
    with pytest.raises(InputError, match=r"--urdf .*is not a directory"):
        check_file(tmp_path / "run" / "metrics.json" / "arm.urdf", "--urdf")
