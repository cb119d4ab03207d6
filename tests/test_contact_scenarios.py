"""The contact scenarios of issue 11 and the fault outcomes, through the loop, on both plants.

* ``approach-and-slide``: the CRS arm from 2 cm off the circle; ``lift-off-recovery``: an
  external pull separates the tool mid-task; ``touch-tapping``: five taps of the Touch on
  MuJoCo.
* Every fault of the fault layer injected into the CRS task (robust start-up) at 9 s, while
  the tool slides: the transient ones are survived with the contact kept, the persistent
  ones end in a safe stop; never a NaN torque, and the tool moves at most 10 mm between the
  fault and standstill.
"""

import numpy as np
import pytest

from palpate.errors import InputError
from palpate.metrics import _runs
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.status import Status

PLANTS = ["rigid", "mujoco"]


def _run(name: str, plant: str, *sets: str):
    result = run_scenario(load_scenario(name, [f'plant.type="{plant}"', *sets]))
    return result, result.metrics


def test_approach_and_slide_on_the_rigid_plant():
    result, m = _run("approach-and-slide", "rigid")
    assert result.ok and m["contact_losses"] == 0 and m["acquisitions"] == 1
    assert [t[1:] for t in m["phase_transitions"]] == [["warmup", "approach"],
                                                     ["approach", "contact"]]
    assert 0.0 <= m["detection_latency_s"] <= 0.020
    assert m["rms_force_error_after_settle_N"] <= 0.01 * 10.0
    assert m["final_normal_angle_error_deg"] <= 0.5
    assert m["impact_impulse_Ns"] > 0.0  # the inelastic impact of the 1 cm/s approach


def test_a_duration_from_the_touch_ends_the_run_when_its_path_has_run():
    """``task.duration_from = "touch"``: the run is allocated the longest approach beyond
    ``task.duration`` and ends at the sample where the task clock, which starts at the
    touch, has run ``task.duration``; the paper's start-up has no touch to count from."""
    sets = ["task.duration=0.3", "task.duration_from=touch", "settle_time_s=0"]
    sc = load_scenario("approach-and-slide", sets)
    # warm-up 0.2 s, a 0.1 m line at 1 cm/s with 0.3 s ramps
    assert sc.n_samples == 300 + 200 + 10_300 and sc.task_samples == 300
    result = run_scenario(sc)
    phase = result.log.phase
    switch = int(np.flatnonzero(phase == 0)[0])
    assert result.ok and len(phase) == switch + 300 and (phase[switch:] == 0).all()
    with pytest.raises(InputError, match="duration_from"):
        load_scenario("paper-simulation", ["task.duration_from=touch"])


def test_approach_and_slide_on_mujoco_keeps_the_impact_below_twice_the_force():
    result, m = _run("approach-and-slide", "mujoco", "task.duration=8.0")
    assert result.ok and m["contact_losses"] == 0
    assert 0.0 <= m["detection_latency_s"] <= 0.020
    assert 0.0 < m["impact_peak_force_N"] <= 2 * 10.0


def test_lift_off_recovery_separates_reacquires_and_finishes():
    result, m = _run("lift-off-recovery", "rigid")
    log = result.log
    assert result.ok and m["contact_losses"] == 1 and m["acquisitions"] == 2
    (start, stop), = [(a, b) for a, b in _runs(~(log.lam > 0.0)) if log.t[a] > 1.0]
    assert log.t[start] == pytest.approx(5.0, abs=2e-3)  # the pull
    assert (stop - start) * 1e-3 >= 0.020 and m["longest_contact_loss_s"] <= 1.0
    assert [t[1:] for t in m["phase_transitions"]] == [
        ["warmup", "contact"], ["contact", "reapproach"], ["reapproach", "contact"]]
    assert np.all(log.lam[stop:] > 0.0)  # and it finishes the task in contact


def test_touch_tapping_five_acquisitions_five_retreats():
    result, m = _run("touch-tapping", "mujoco")
    assert result.ok and m["contact_losses"] == 0
    assert m["acquisitions"] == 5
    assert sum(1 for t in m["phase_transitions"] if t[2] == "retreat") == 5
    free = result.log.phase == 5
    assert np.mean(result.log.lam[free] == 0.0) > 0.95  # lifted off between taps


TRANSIENT = [
    '{type="nan", t_s=9.0}',
    '{type="spike", t_s=9.0, joint=1, magnitude=0.1}',
    '{type="dropout", t_s=9.0, samples=5}',
    '{type="jitter", t_s=9.0, delay_fraction=0.5}',
]
PERSISTENT = [
    ('{type="stuck", t_s=9.0, joint=0}', Status.SAFE_STOP_STUCK_ENCODER),
    ('{type="nan", t_s=9.0, samples=60}', Status.SAFE_STOP_SENSOR),
]
FAULTED = ["task.duration=9.6", "settle_time_s=2.0"]


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("fault", TRANSIENT)
def test_transient_faults_are_survived_with_the_contact_kept(plant, fault):
    result, m = _run("lift-off-recovery", plant, *FAULTED, f"faults=[{fault}]")
    assert result.ok, result.message
    assert m["contact_losses"] == 0 and m["stop_reason"] is None
    assert np.isfinite(result.log.tau).all()


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize(("fault", "status"), PERSISTENT)
def test_persistent_faults_end_in_a_safe_stop_within_10_mm(plant, fault, status):
    result, _ = _run("lift-off-recovery", plant, *FAULTED, f"faults=[{fault}]")
    log = result.log
    assert result.status == status, result.message
    assert log.brake[-1] == 1 and np.isfinite(log.tau).all()
    k = int(np.searchsorted(log.t, 9.0 - 1e-9))
    travel = np.linalg.norm(log.x[k:, :2] - log.x[k, :2], axis=1).max()
    assert travel <= 0.010
