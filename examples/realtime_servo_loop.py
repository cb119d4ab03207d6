"""Drive palpate's controller from your own servo loop (here: the rigid plant in Python).

The controller object is what a real arm's 1 kHz loop would call: it receives the time and
the joint reading (None when none arrived), nothing else, and returns the torque in a
preallocated buffer. Its safety supervisor may end in a safe stop: the loop then engages
the brakes (``controller.brake``) and stops, reporting ``controller.stop_reason``.

Run: ``python examples/realtime_servo_loop.py [--seconds 1.0]``
"""

from __future__ import annotations

import argparse

import numpy as np

import palpate
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.sim import rigid, sensor
from palpate.sim.inputs import allocate_input
from palpate.sim.truth import allocate_truth
from palpate.status import Status


def main(seconds: float) -> float:
    """Run ``seconds`` of the paper's simulation sample by sample; returns the last λ error."""
    # (no metrics here: the settling time only has to fit into the shorter run)
    scenario = load_scenario("paper-simulation", [f"task.duration={seconds}",
                                                  "settle_time_s=0.0"])
    built = build(scenario)  # the "hardware": plant, encoders
    controller = palpate.Controller(scenario)  # what runs on the robot's computer
    model, plant = rigid.make(built)
    sensor_state, truth = built.sensor_state, allocate_truth(built.robot.n)
    u = allocate_input(built.robot.n)  # what reaches the robot: torques, brakes, pushes
    for k in range(built.n_samples):
        t = k * scenario.controller.T
        sensor_state, q_read = sensor.sense(built.sensor, sensor_state, plant.q,
                                            np.zeros(built.robot.n))
        u.tau[:] = controller.step(t, q_read)
        if controller.brake:  # a real arm: engage the brakes, cut the drives' power
            raise SystemExit(f"safe stop at t = {t:.3f} s: {controller.stop_reason.message}")
        if rigid.advance(model, plant, u, truth) != Status.OK:
            raise SystemExit(f"lost contact at t = {t:.3f} s")
    lam = float(plant.lam[0])
    lam_d = controller.estimates.reference.lam_d
    print(f"after {seconds} s: λ = {lam:.4f} N (λ_d = {lam_d} N), "
          f"λ̂ = {controller.estimates.lam_hat:.4f} N")
    return lam - lam_d


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0)
    main(parser.parse_args().seconds)
