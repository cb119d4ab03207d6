"""The palpation scenario's inclusion and its k̂ map (palpate.palpation, issue 23): the
seeded stiffness field, the plane-referenced map and the Gaussian peak fit, on synthetic
data (no closed loop: see docs/soft.md for the tissue-palpation runs)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from palpate import palpation
from palpate.errors import InputError
from palpate.scenarios import load_scenario, to_toml, validate
from palpate.sim import soft_contact

SIGMA = 0.005


def gaussian_k(u, v, u0, v0, base=2e3, peak=1.8e4, sigma=SIGMA):
    return base + peak * np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * sigma**2))


def raster(n_lines=6, spacing=0.015, half_length=0.045, per_line=900):
    """The tissue-palpation raster's sample points (u, v) in the face's axes [m]."""
    u = np.tile(np.linspace(-half_length, half_length, per_line), n_lines)
    v = np.repeat((np.arange(n_lines) - (n_lines - 1) / 2) * spacing, per_line)
    return u, v


def test_the_seeded_field_is_the_issues_bump_inside_the_face():
    centres = []
    for seed in range(40):
        sc = load_scenario("tissue-palpation", [f"seed={seed}"])
        spec = sc.inclusion
        c = palpation.inclusion_center(spec, seed)
        assert np.all(np.abs(c) <= 0.05 - 0.02)  # 2 cm inside the 10 cm face
        centres.append(c)
        if seed < 2:  # the surface's stiffness is the bump, r in the face's plane
            C = soft_contact.soft_contact(sc.surface, 2e3, 5.0, 2.0)
            p0 = palpation.center_point(spec, seed)
            for dr, k in ((0.0, 2e4), (SIGMA, 2e3 + 1.8e4 * np.exp(-0.5)), (0.05, 2e3)):
                x = p0 + np.array([dr * 0.6, dr * 0.8, 1e-3])  # 1 mm off the plane: same r
                assert soft_contact.stiffness_at(C, x) == pytest.approx(k, rel=1e-9)
    centres = np.array(centres)
    assert len(np.unique(centres[:, 0])) == 40  # the seed draws it
    assert np.ptp(centres[:, 0]) > 0.04 and np.ptp(centres[:, 1]) > 0.04  # over the face
    again = load_scenario("tissue-palpation", ["seed=3"])
    assert again.surface.stiffness == load_scenario("tissue-palpation",
                                                    ["seed=3"]).surface.stiffness


def test_an_inclusion_round_trips_and_conflicts_with_another_stiffness():
    sc = load_scenario("tissue-palpation", ["seed=2"])
    assert validate(tomllib.loads(to_toml(sc))) == sc  # a run's scenario read back
    with pytest.raises(InputError, match="inclusion"):
        load_scenario("tissue-palpation", ["surface.stiffness=1e4"])
    with pytest.raises(InputError, match="orthogonal"):
        load_scenario("tissue-palpation", ["inclusion.face_v=[1.0, 0.0, 0.0]"])
    with pytest.raises(InputError, match="stiffness_adaptation"):
        palpation.check_inclusion(load_scenario("tissue-palpation",
                                                ["controller.stiffness_adaptation=false"]))


@pytest.mark.parametrize("u0, v0", [(0.0, 0.015), (-0.021, 0.013), (0.012, -0.03)])
def test_the_bump_fit_finds_a_peak_between_raster_lines(u0, v0):
    """Lines 3 σ apart: the fitted peak is between lines, within 1 mm, its ratio within 3 %
    with 1 % noise on k̂."""
    u, v = raster()
    k = gaussian_k(u, v, u0, v0)
    k *= 1 + 0.01 * np.random.default_rng(0).standard_normal(k.size)
    fit = palpation.fit_bump(u, v, k)
    assert np.hypot(fit.u0 - u0, fit.v0 - v0) < 1e-3
    assert fit.ratio == pytest.approx(10.0, rel=0.03)
    assert fit.sigma == pytest.approx(SIGMA, rel=0.05)
    sampled = k.max() / np.median(k)  # what the lines saw: much less than the peak
    if v0 == 0.015:  # midway between two lines, 1.5 σ from each
        assert sampled < 4.2  # 1 + 9 exp(-1.125) = 3.93


def test_the_map_reads_the_penetration_off_a_fitted_plane():
    """A tool pressed at 2 N over a tilted face: the map's k̂ is λ̂/δ with δ from the height
    above the plane fitted to the base's points (the inclusion's raised points rejected),
    so the fit finds the bump; a base stiffness off by ε scales the peak's ratio by about
    1 + 9 ε (the sensitivity docs/soft.md states)."""
    u, v = raster()
    u0, v0 = 0.004, -0.0065
    k = gaussian_k(u, v, u0, v0)
    lam = 2.0 + 0.005 * np.sin(np.arange(u.size) / 50.0)
    normal = np.array([0.05, -0.03, 1.0])
    normal /= np.linalg.norm(normal)
    e_u = np.cross([0.0, 1.0, 0.0], normal)
    e_u /= np.linalg.norm(e_u)
    e_v = np.cross(normal, e_u)
    face = np.array([0.48, 0.11, 0.43])
    points = face + np.outer(u, e_u) + np.outer(v, e_v) - np.outer(lam / k, normal)
    m = palpation.stiffness_map(points, lam, normal + np.array([0.01, 0.0, 0.0]), 2e3)
    assert np.allclose(np.sort(m.k), np.sort(k), rtol=5e-3)
    fit = palpation.fit_bump(m.u, m.v, m.k)
    true = face + u0 * e_u + v0 * e_v
    d = palpation.peak_point(m, fit) - true  # the map's plane is the pressed one, 1 mm down
    assert np.linalg.norm(d - (d @ normal) * normal) < 2e-4
    assert fit.ratio == pytest.approx(10.0, rel=0.01)
    off = palpation.fit_bump(*palpation.stiffness_map(points, lam, normal, 2e3 * 1.01)[:3])
    assert off.ratio == pytest.approx(10.0 * (1 + 9 * 0.01), rel=0.03)
    spec = load_scenario("tissue-palpation").inclusion
    assert palpation.in_plane_distance(spec, [0.0, 0.003, 0.5], [0.004, 0.0, 0.0]) == (
        pytest.approx(0.005))


@pytest.mark.heavy
def test_tissue_palpation_tracks_the_field_along_its_first_line():
    """The one closed loop (a combination no other test compiles: UR5, soft rigid-family
    plant, stiffness stage; see docs/soft.md for its cost): the inclusion put on the first
    raster line, 11 s (the touch, the 3 s window, the first 5 cm of the line). k̂ follows
    the field along the line: base within 5 %, its peak where the bump is (2 mm) and
    within 35 % of k there (the normal estimate's error, docs/soft.md)."""
    from palpate.control import phases
    from palpate.run import run_scenario

    sc = load_scenario("tissue-palpation", ["task.duration=11.0",
                                             "inclusion.center=[-0.03, -0.0375]"])
    result = run_scenario(sc)
    log = result.log
    assert result.ok
    centre = palpation.center_point(sc.inclusion, sc.seed)
    r = np.hypot(log.x[:, 0] - centre[0], log.x[:, 1] - centre[1])
    k = gaussian_k(r, 0.0, 0.0, 0.0)
    contact = log.phase == phases.CONTACT
    first = int(np.argmax(contact))
    tracked = contact & np.isfinite(log.k_hat) & (np.arange(len(log.t)) > first + 3000)
    base = tracked & (r > 0.02)
    assert np.median(np.abs(log.k_hat[base] / k[base] - 1)) < 0.05
    peak = np.flatnonzero(tracked)[np.argmax(log.k_hat[tracked])]
    assert r[peak] < 0.002
    assert log.k_hat[peak] == pytest.approx(k[peak], rel=0.35)
    assert log.k_hat[peak] > 5 * np.median(log.k_hat[base])
