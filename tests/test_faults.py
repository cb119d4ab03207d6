"""The fault layer: scenario specs, the two kernels, and faults injected in closed loops.

Reading faults are checked against the reading the sensor gives for the logged true
joint positions (the controller sees a fault only through ``y``); the external pull
against the rigid plant's multiplier. Both plants run every reading fault (0.3 s each).
"""

from __future__ import annotations

import numpy as np
import pytest

from palpate import loop
from palpate.errors import InputError
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.sim import faults, sensor
from palpate.sim.faults import FaultSpec
from palpate.sim.truth import allocate_truth
from palpate.status import Status


def _faults(*tables: str) -> str:
    """A ``faults=[...]`` override from inline TOML tables."""
    return f"faults=[{', '.join(tables)}]"


# --- specs ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("table", "message"), [
    ('{type="spike", t_s=1.0}', "faults.0: fault type 'spike' needs magnitude"),
    ('{type="spike", t_s=1.0, magnitude=0.0}', "magnitude: a spike of 0 rad"),
    ('{type="spike", t_s=1.0, magnitude=0.1, samples=2}',
     "samples: not a key of fault type 'spike' (its optional keys: joint, magnitude)"),
    ('{type="jitter", t_s=1.0}', "fault type 'jitter' needs delay_fraction"),
    ('{type="jitter", t_s=1.0, delay_fraction=1.5}',
     "faults.0.delay_fraction: Input should be less than or equal to 1"),
    ('{type="dropout", t_s=1.0, samples=2, duration_s=0.1}', "samples or duration_s, not both"),
    ('{type="dropout", t_s=-1.0}', "faults.0.t_s: Input should be greater than or equal to 0"),
    ('{type="dropout", t_s=1.0, samples=0}', "faults.0.samples: Input should be greater"),
    ('{type="external_pull", t_s=1.0, force=[0.0, 1.0, 0.0]}',
     "fault type 'external_pull' needs duration_s (or samples)"),
    ('{type="external_pull", t_s=1.0, duration_s=0.1}', "fault type 'external_pull' needs force"),
    ('{type="external_pull", t_s=1.0, duration_s=0.1, force=[0.0, 1.0]}', "faults.0.force"),
    ('{type="external_pull", t_s=1.0, duration_s=0.1, force=[0.0, 1.0, 0.0], joint=1}',
     "joint: not a key of fault type 'external_pull'"),
    ('{type="stuck", t_s=25.0}', "faults.0.t_s = 25.0 s starts after the last sample; allowed: "
     "0 to 24.999 s"),
    ('{type="nan", t_s=24.9, duration_s=0.2}', "faults.0: t_s = 24.9 s with duration_s = 0.2 s "
     "ends after task.duration = 25 s"),
    ('{type="nan", t_s=1e308, duration_s=1e308}', "faults.0.t_s = 1e+308 s starts after"),
    ('{type="nan", t_s=1.0, samples=100000000000000000}', "faults.0: t_s = 1.0 s with samples"),
    ('{type="boom", t_s=1.0}', "faults.0.type: Input should be 'dropout', 'nan', 'stuck', "
     "'spike', 'jitter' or 'external_pull'"),
    ('{type="nan", t_s=1.0, when=2}', "faults.0.when: Extra inputs are not permitted"),
])
def test_bad_fault_specs_are_input_errors_naming_the_field(table, message):
    with pytest.raises(InputError) as err:
        load_scenario("paper-simulation", [_faults(table)])
    assert message in str(err.value)
    assert str(err.value).startswith("paper-simulation: ")


def test_a_joint_out_of_range_is_an_input_error_of_the_build():
    sc = load_scenario("paper-simulation", [_faults('{type="spike", t_s=1.0, magnitude=0.1}',
                                                    '{type="stuck", t_s=1.0, joint=3}')])
    with pytest.raises(InputError, match=r"faults\.1\.joint = 3: allowed 0 to 2 \(the robot "
                                         r"has 3 joints\)"):
        build(sc)


def test_faults_load_from_a_toml_array_of_tables(tmp_path):
    text = (resources_text("paper-simulation") + '\n[[faults]]\ntype = "dropout"\nt_s = 0.5\n'
            'samples = 3\njoint = 0\n\n[[faults]]\ntype = "external_pull"\nt_s = 1.0\n'
            'duration_s = 0.02\nforce = [0.0, 5.0, 0.0]\n')
    path = tmp_path / "faulty.toml"
    path.write_text(text)
    sc = load_scenario(str(path))
    assert [f.type for f in sc.faults] == ["dropout", "external_pull"]
    F = build(sc).faults
    np.testing.assert_array_equal(F.kind, [faults.DROPOUT, faults.EXTERNAL_PULL])
    np.testing.assert_array_equal(F.start, [500, 1000])
    np.testing.assert_array_equal(F.stop, [503, 1020])
    np.testing.assert_array_equal(F.joint, [0, -1])
    np.testing.assert_array_equal(F.force, [[0, 0, 0], [0, 5.0, 0]])


def resources_text(name: str) -> str:
    from importlib import resources

    return (resources.files("palpate.scenarios") / "builtin" / f"{name}.toml").read_text()


def test_windows_in_samples():
    T, K = 1e-3, 1000
    # 0.2 / 1e-3 = 200.00000000000003: still the sample at 0.2 s
    assert FaultSpec(type="nan", t_s=0.2).window(T, K) == (200, 201)
    assert FaultSpec(type="nan", t_s=0.2105, duration_s=0.003).window(T, K) == (211, 214)
    assert FaultSpec(type="nan", t_s=0.2, duration_s=0.03).window(T, K) == (200, 230)
    assert FaultSpec(type="nan", t_s=0.2, duration_s=1e-5).window(T, K) == (200, 201)
    assert FaultSpec(type="dropout", t_s=0.0, samples=5).window(T, K) == (0, 5)
    assert FaultSpec(type="stuck", t_s=0.5).window(T, K) == (500, 1000)  # persistent
    assert FaultSpec(type="stuck", t_s=0.5, samples=2).window(T, K) == (500, 502)
    assert FaultSpec(type="spike", t_s=0.5, magnitude=1.0).window(T, K) == (500, 501)
    F = faults.fault_params((FaultSpec(type="jitter", t_s=0.5, delay_fraction=-0.25),), T, K, 3)
    assert F.value[0] == -0.25 * T


# --- the kernels ---------------------------------------------------------------------------
def test_reading_faults_kernel_sample_by_sample():
    """Every reading fault on a synthetic reading sequence, against the rules by hand."""
    T, K, n = 1e-3, 12, 3
    specs = (FaultSpec(type="dropout", t_s=2e-3, samples=2, joint=0),
             FaultSpec(type="nan", t_s=5e-3, joint=1),
             FaultSpec(type="stuck", t_s=6e-3, joint=2),
             FaultSpec(type="spike", t_s=3e-3, magnitude=0.01),
             FaultSpec(type="jitter", t_s=8e-3, delay_fraction=0.5),
             FaultSpec(type="external_pull", t_s=0.0, duration_s=T * K, force=(1.0, 2.0, 3.0)))
    F = faults.fault_params(specs, T, K, n)
    rng = np.random.default_rng(1)
    clean = rng.normal(size=(K, n))
    qd = rng.normal(size=(K, n))
    y0 = rng.normal(size=n)
    S = faults.fault_state(F, y0)
    truth = allocate_truth(n)
    delivered = []
    for k in range(K):
        y = clean[k].copy()
        truth.qd[:] = qd[k]
        faults.reading_faults_into(F, S, k, truth, y, n)
        delivered.append(y)
    got = np.array(delivered)
    want = clean.copy()
    want[2:4, 0] = clean[1, 0]  # dropout: the last delivered reading of joint 0, held
    want[5, 1] = np.nan
    want[6:, 2] = clean[6, 2]  # stuck from 6 ms on, for good
    want[3] += 0.01  # spike, every joint
    want[8] += 0.5 * T * qd[8]  # jitter: read half a period late
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(S.last, want[-1])


def test_dropout_at_the_start_holds_the_start_reading():
    F = faults.fault_params((FaultSpec(type="dropout", t_s=0.0, samples=2),), 1e-3, 10, 2)
    S = faults.fault_state(F, np.array([0.1, 0.2]))
    y = np.array([5.0, 6.0])
    faults.reading_faults_into(F, S, 0, allocate_truth(2), y, 2)
    np.testing.assert_array_equal(y, [0.1, 0.2])


def test_pull_kernel_and_no_faults_touch_nothing():
    T = 1e-3
    F = faults.fault_params((
        FaultSpec(type="external_pull", t_s=2e-3, samples=3, force=(1.0, 0.0, -2.0)),
        FaultSpec(type="external_pull", t_s=3e-3, samples=1, force=(0.5, 0.5, 0.5))), T, 10, 3)
    f = np.full(3, 7.0)
    seen = []
    for k in range(7):
        faults.pull_into(F, k, f)
        seen.append(f.copy())
    np.testing.assert_array_equal(seen, [[0, 0, 0], [0, 0, 0], [1, 0, -2], [1.5, 0.5, -1.5],
                                         [1, 0, -2], [0, 0, 0], [0, 0, 0]])
    none = faults.no_faults()
    f = np.full(3, 7.0)
    y = np.array([np.nan, 1.0, -0.0])
    S = faults.fault_state(none, np.zeros(3))
    faults.pull_into(none, 0, f)
    faults.reading_faults_into(none, S, 0, allocate_truth(3), y, 3)
    np.testing.assert_array_equal(f, 7.0)
    np.testing.assert_array_equal(y, [np.nan, 1.0, -0.0])
    np.testing.assert_array_equal(S.last, 0.0)


# --- closed loops --------------------------------------------------------------------------
READING_FAULTS = (
    '{type="dropout", t_s=0.05, samples=5, joint=0}',
    '{type="spike", t_s=0.1, magnitude=2e-4, joint=1}',
    '{type="jitter", t_s=0.15, delay_fraction=0.5}',
    '{type="stuck", t_s=0.25, joint=2}',
    '{type="nan", t_s=0.29}',
)


def _clean_reading(built, q, k):
    """What the sensor reads for the true ``q`` at sample ``k`` (no delay in either scenario)."""
    assert built.sensor.delay == 0
    return sensor.sense(built.sensor, built.sensor_state, q, built.noise[k])[1]


@pytest.mark.parametrize("name", ["paper-simulation", "paper-experiment"])
def test_reading_faults_in_the_closed_loop(name):
    """Each reading fault shows in ``y`` exactly as specified, on both plants; before the
    first fault the run is bit for bit the run without faults."""
    base = [f"task.duration={0.3}", "settle_time_s=0.0"]
    clean = run_scenario(load_scenario(name, base))
    faulty = run_scenario(load_scenario(name, [*base, _faults(*READING_FAULTS)]))
    built = faulty.built
    T = built.scenario.controller.T
    log = faulty.log
    k = {t: round(t / T) for t in (0.05, 0.1, 0.15, 0.25, 0.29)}
    for field in loop.Log._fields:  # nothing differs before the first fault
        np.testing.assert_array_equal(getattr(log, field)[:k[0.05]],
                                      getattr(clean.log, field)[:k[0.05]], err_msg=field)
    read = np.array([_clean_reading(built, log.q[j], j) for j in range(len(log.t))])
    y = log.y
    # dropout: joint 0 repeats the reading before the fault for 5 samples
    d = k[0.05]
    np.testing.assert_array_equal(y[d:d + 5, 0], read[d - 1, 0])
    np.testing.assert_array_equal(y[d:d + 5, 1:], read[d:d + 5, 1:])
    assert not np.array_equal(read[d:d + 5, 0], np.full(5, read[d - 1, 0]))  # it moved
    np.testing.assert_array_equal(y[d + 5], read[d + 5])
    # spike: +0.2 mrad on joint 1, one sample
    s = k[0.1]
    np.testing.assert_array_equal(y[s], read[s] + np.array([0.0, 2e-4, 0.0]))
    np.testing.assert_array_equal(y[s + 1], read[s + 1])
    # jitter: half a period late, y + (T/2) q̇ on every joint
    j = k[0.15]
    np.testing.assert_array_equal(y[j], read[j] + (0.5 * T) * log.qd[j])
    assert np.abs(y[j] - read[j]).max() > 0.0
    np.testing.assert_array_equal(y[j + 1], read[j + 1])
    # stuck: joint 2 frozen at its reading at 0.25 s from then on
    st = k[0.25]
    np.testing.assert_array_equal(y[st:k[0.29], 2], read[st, 2])
    np.testing.assert_array_equal(y[st:k[0.29], :2], read[st:k[0.29], :2])
    # NaN: the whole reading at 0.29 s; the supervisor holds the last valid reading for the
    # controller (the log's held series) and the run goes on, with no NaN torque
    assert np.isnan(y[k[0.29]]).all()
    assert log.held[k[0.29]] == 1
    assert len(log.t) == len(clean.log.t) and faulty.ok
    assert np.isfinite(log.tau).all()


def test_external_pull_changes_the_rigid_multiplier_by_its_normal_component():
    """A 4 N pull along the outward normal on the push (22 N at 0.1 s, the paper's start
    transient): the rigid surface absorbs it, λ drops by 4 N while the motion and the
    readings stay as they were (to the small tangential part of a world-fixed pull as the
    normal turns); a 40 N pull separates the tool (λ = 0, φ > 0), and with "stop" ends the
    run at once."""
    base = ["task.duration=0.3", "settle_time_s=0.0"]
    clean = run_scenario(load_scenario("paper-simulation", base)).log
    k0, k1 = 100, 130
    normal = clean.normal[k0, :2]  # the true outward normal (x, y) at 0.1 s

    def pull(force: float, *extra: str):
        fx, fy = (float(force * c) for c in normal)
        table = f'{{type="external_pull", t_s=0.1, duration_s=0.03, force=[{fx}, {fy}, 0.0]}}'
        return run_scenario(load_scenario("paper-simulation", [*base, *extra, _faults(table)]))

    small = pull(4.0).log
    np.testing.assert_array_equal(small.lam[:k0 + 1], clean.lam[:k0 + 1])  # λ(t_k⁻)
    drop = clean.lam[k0 + 1:k1 + 1] - small.lam[k0 + 1:k1 + 1]
    print(f"\n4 N pull: λ drops by {drop.min():.9f} .. {drop.max():.9f} N")
    np.testing.assert_allclose(drop, 4.0, rtol=0, atol=2e-4)
    np.testing.assert_allclose(small.y[:k1 + 1], clean.y[:k1 + 1], rtol=0, atol=1e-6)

    assert clean.lam[k0:k1 + 1].max() < 30.0
    big = pull(40.0, 'plant.on_separation="free"')
    assert big.ok
    log = big.log
    assert (log.lam[k0 + 1:k1] == 0.0).all()
    assert log.phi[k0 + 10] > 1e-6 and log.phi[k1] > log.phi[k0 + 10]
    stopped = pull(40.0)  # the paper scenario's "stop"
    assert stopped.status == Status.LOST_CONTACT and len(stopped.log.t) == k0 + 1
