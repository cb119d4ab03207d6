"""The planar arm's kernels (robots/planar.py) against the general ones, and the dispatch.

The CRS arm is planar; a random planar chain adds what the CRS lacks (offsets along z,
products of inertia, gravity with a z component, a tool point off the plane), none of which
may enter the joint torques.
"""

import numpy as np
import pytest
from numba import njit

from palpate.robots import chain, load, planar
from palpate.robots.chain import ChainParams


def _random_planar(n: int, seed: int) -> ChainParams:
    rng = np.random.default_rng(seed)
    inertia = []
    for _ in range(n):
        A = 0.05 * rng.normal(size=(3, 3))
        inertia.append(A @ A.T + 0.01 * np.eye(3))  # with products of inertia
    return chain.specialized(ChainParams(
        0.2 * rng.normal(size=(n, 3)), np.tile(np.eye(3), (n, 1, 1)),
        np.tile([0.0, 0.0, 1.0], (n, 1)), rng.uniform(0.5, 2.0, n),
        0.1 * rng.normal(size=(n, 3)), np.array(inertia), rng.uniform(0.0, 0.1, n),
        rng.uniform(0.0, 0.5, n), np.array([1.0, -9.0, 2.5]), np.array([0.1, 0.02, 0.03]),
        np.eye(3), np.array([0, 1, 5, 0][:n]), np.zeros(n), np.zeros((n, n)),
        chain.joint_ids_of(n)))


CHAINS = {
    "crs-a465-planar": load("crs-a465-planar").params,
    "random-planar-4": _random_planar(4, 1),
}


def test_only_chains_turning_about_base_z_are_planar():
    assert load("crs-a465-planar").params.planar == (True,)
    assert load("geomagic-touch").params.planar == ()
    assert CHAINS["random-planar-4"].planar == (True,)
    P = CHAINS["random-planar-4"]
    tilted = P.joint_axis.copy()
    tilted[2] = [0.0, 1e-12, 1.0]  # within round-off of planar is not planar
    assert chain.specialized(P._replace(joint_axis=tilted)).planar == ()
    turned = P.joint_rot.copy()
    turned[1] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # about z, not identity
    assert chain.specialized(P._replace(joint_rot=turned)).planar == ()


@pytest.mark.parametrize("name", CHAINS)
def test_planar_kernels_agree_with_the_general_ones(name):
    P = CHAINS[name]
    G = P._replace(planar=())
    n = P.mass.shape[0]
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, qd, qdd = rng.uniform(-3.0, 3.0, (3, n))
        Wp, Wg = chain.chain_work(n), chain.chain_work(n)
        Hp, Hg = np.empty((n, n)), np.empty((n, n))
        chain.position_into(P, q, Wp, Hp)
        chain.position_into(G, q, Wg, Hg)
        for field in ("origins", "axes", "rots", "tip", "coms", "Jv"):
            np.testing.assert_allclose(getattr(Wp, field), getattr(Wg, field), rtol=0,
                                       atol=1e-14, err_msg=field)
        np.testing.assert_allclose(Hp, Hg, rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(Hp, Hp.T)
        for damped in (False, True):
            tp, tg = np.empty(n), np.empty(n)
            chain.newton_euler_into(P, Wp, qd, qdd, damped, tp)
            chain.newton_euler_into(G, Wg, qd, qdd, damped, tg)
            np.testing.assert_allclose(tp, tg, rtol=1e-13, atol=1e-13 * np.abs(tg).max())
        np.testing.assert_allclose(chain.gravity_torque(P, q), chain.gravity_torque(G, q),
                                   rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(chain.jacobian_dot_qd(P, q, qd),
                                   chain.jacobian_dot_qd(G, q, qd), rtol=1e-13, atol=1e-14)


@njit(cache=False)
def _compiled_evaluation(P, q, W, H, qd, tau):
    chain.position_into(P, q, W, H)
    chain.newton_euler_into(P, W, qd, W.zero, True, tau)


def test_compiled_code_takes_the_planar_kernels():
    """Inside compiled code the dispatch picks the planar kernels for a planar chain (bit
    for bit those that Python reaches) and the general ones otherwise."""
    P = CHAINS["crs-a465-planar"]
    q, qd = np.array([0.3, -1.2, 0.7]), np.array([0.5, -0.4, 1.1])
    results = {}
    for chain_params in (P, P._replace(planar=())):
        W, H, tau = chain.chain_work(3), np.empty((3, 3)), np.empty(3)
        _compiled_evaluation(chain_params, q, W, H, qd, tau)
        results[chain_params.planar] = (W.tip.copy(), H, tau)
    W, H, tau = chain.chain_work(3), np.empty((3, 3)), np.empty(3)
    planar.frames(P, q, W)
    planar.bodies(P, W)
    planar.mass_matrix(P, W, H)
    planar.newton_euler(P, W, qd, W.zero, True, tau)
    for got, want in zip(results[(True,)], (W.tip, H, tau), strict=True):
        np.testing.assert_array_equal(got, want)
    # the general kernels round differently somewhere: the two paths are distinct code
    assert any(not np.array_equal(a, b)
               for a, b in zip(results[(True,)], results[()], strict=True))
