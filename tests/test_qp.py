"""The box-QP backends (controllers/qp.py): DAQP and OSQP, real solvers, no mocks."""

import numpy as np
import pytest

from controllers.qp import (
    BACKENDS,
    DAQPBackend,
    OSQPBackend,
    QPStatus,
    SplitQP,
    independent_blocks,
    make_qp,
)

TIGHT_OSQP = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}


def random_box_qp(seed: int, n: int = 30, scale: float = 20.0):
    """A random SPD Hessian (condition ~1e3) and a linear term large enough to hit bounds."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    H = Q @ np.diag(np.logspace(0, 3, n)) @ Q.T
    H = 0.5 * (H + H.T)
    f = scale * rng.standard_normal(n)
    lb = -rng.uniform(0.5, 2.0, n)
    ub = rng.uniform(0.5, 2.0, n)
    return H, f, lb, ub


def kkt_residuals(H, f, z, lam, lb, ub):
    """Return (stationarity, primal infeasibility, complementarity) residuals."""
    stat = np.abs(H @ z + f + lam).max()
    primal = max(np.max(lb - z), np.max(z - ub), 0.0)
    up = np.maximum(lam, 0.0)
    lo = np.maximum(-lam, 0.0)
    compl = max(np.max(up * np.abs(ub - z)), np.max(lo * np.abs(z - lb)))
    return stat, primal, compl


@pytest.mark.parametrize("seed", range(5))
def test_daqp_solution_satisfies_the_kkt_conditions(seed):
    H, f, lb, ub = random_box_qp(seed)
    res = DAQPBackend(H, lb, ub).solve(f)
    assert res.status is QPStatus.OPTIMAL
    assert res.n_active > 0  # the case is constrained, so the test means something
    stat, primal, compl = kkt_residuals(H, f, res.z, res.lam, lb, ub)
    scale = np.abs(f).max()
    assert stat <= 1e-10 * scale  # H z + f + λ = 0
    assert primal == 0.0  # lb <= z <= ub exactly: the backend projects z onto the box
    assert compl <= 1e-10 * scale  # λ_i ≠ 0 only on an active bound
    # λ > 0 exactly where z sits on ub, λ < 0 where it sits on lb (the documented sign rule).
    assert np.all(np.abs(res.z[res.lam > 0] - ub[res.lam > 0]) <= 1e-9)
    assert np.all(np.abs(res.z[res.lam < 0] - lb[res.lam < 0]) <= 1e-9)
    # Active count: bounds held with equality; weakly active ones (λ = 0) count too.
    assert res.n_active >= np.count_nonzero(res.lam)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("scale", [0.01, 20.0], ids=["interior", "bounds_active"])
def test_daqp_and_osqp_agree_on_the_solution(seed, scale):
    H, f, lb, ub = random_box_qp(seed, scale=scale)
    a = DAQPBackend(H, lb, ub).solve(f)
    b = OSQPBackend(H, lb, ub, **TIGHT_OSQP).solve(f)
    assert a.status is QPStatus.OPTIMAL and b.status is QPStatus.OPTIMAL
    assert np.abs(a.z - b.z).max() <= 1e-7  # in units of z
    assert a.n_active == b.n_active
    if scale < 1:
        assert a.n_active == 0


def test_an_interior_optimum_is_the_newton_step():
    H, f, lb, ub = random_box_qp(0, scale=1e-3)
    res = DAQPBackend(H, lb, ub).solve(f)
    assert res.n_active == 0
    assert np.abs(res.z - np.linalg.solve(H, -f)).max() <= 1e-12
    assert np.abs(res.lam).max() == 0.0


def test_daqp_warm_start_needs_fewer_iterations_for_a_nearby_problem():
    H, f, lb, ub = random_box_qp(1)
    qp = DAQPBackend(H, lb, ub)
    cold = qp.solve(f).iterations
    warm = qp.solve(f * (1 + 1e-4))
    fresh = DAQPBackend(H, lb, ub).solve(f * (1 + 1e-4))
    assert warm.iterations < cold
    assert np.abs(warm.z - fresh.z).max() <= 1e-12  # the warm start changes only the work


@pytest.mark.parametrize("guess", ["all_upper", "all_lower", "none", "random"])
def test_an_active_set_guess_changes_the_work_not_the_optimum(guess):
    H, f, lb, ub = random_box_qp(2)
    ref = DAQPBackend(H, lb, ub).solve(f).z.copy()
    n = len(f)
    active = {
        "all_upper": np.ones(n),
        "all_lower": -np.ones(n),
        "none": np.zeros(n),
        "random": np.random.default_rng(0).integers(-1, 2, n).astype(float),
    }[guess]
    res = DAQPBackend(H, lb, ub).solve(f, active=active)
    assert res.status is QPStatus.OPTIMAL
    assert np.abs(res.z - ref).max() <= 1e-10


def test_bounds_can_change_between_solves():
    H, f, lb, ub = random_box_qp(3)
    for name in BACKENDS:
        opts = TIGHT_OSQP if name == "osqp" else {}
        qp = make_qp(name, H, lb, ub, **opts)
        qp.solve(f)
        moved = qp.solve(f, lb=0.5 * lb, ub=0.5 * ub).z.copy()
        fresh = make_qp(name, H, 0.5 * lb, 0.5 * ub, **opts).solve(f).z
        assert np.abs(moved - fresh).max() <= 1e-7, name


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_crossed_bounds_report_infeasible_without_raising_and_do_not_spoil_the_warm_start(name):
    H, f, lb, ub = random_box_qp(4)
    opts = TIGHT_OSQP if name == "osqp" else {}
    qp = make_qp(name, H, lb, ub, **opts)
    ref = qp.solve(f).z.copy()
    bad = qp.solve(f, lb=ub + 1.0, ub=lb)
    assert bad.status is QPStatus.INFEASIBLE and not bad.success
    again = qp.solve(f, lb=lb, ub=ub)
    assert again.status is QPStatus.OPTIMAL
    assert np.abs(again.z - ref).max() <= 1e-7


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_a_non_finite_linear_term_fails_without_raising(name):
    H, f, lb, ub = random_box_qp(0)
    qp = make_qp(name, H, lb, ub)
    f_bad = f.copy()
    f_bad[3] = np.nan
    res = qp.solve(f_bad)
    assert res.status is QPStatus.FAILED and not res.success
    assert qp.solve(f).status is QPStatus.OPTIMAL


@pytest.mark.parametrize("name", sorted(BACKENDS))
@pytest.mark.parametrize("seed", range(3))
def test_solving_from_the_unconstrained_minimiser_gives_the_solution_of_solve_f(name, seed):
    H, f, lb, ub = random_box_qp(seed)
    opts = TIGHT_OSQP if name == "osqp" else {}
    ref = make_qp(name, H, lb, ub, **opts).solve(f)
    z_ref, lam_ref = ref.z.copy(), ref.lam.copy()
    qp = make_qp(name, H, lb, ub, **opts)
    z_unc = np.linalg.solve(H, -f)  # an independent z* = −H⁻¹ f
    assert np.abs(qp.unconstrained_minimiser(f) - z_unc).max() <= 1e-10 * np.abs(z_unc).max()
    res = qp.solve_from_unconstrained(z_unc)
    assert res.status is QPStatus.OPTIMAL
    tol = 1e-10 if name == "daqp" else 1e-7
    assert np.abs(res.z - z_ref).max() <= tol
    # The multipliers are those of the problem in z, whichever form it was posed in.
    assert np.abs(res.lam - lam_ref).max() <= 1e3 * tol * max(1.0, np.abs(lam_ref).max())
    stat, primal, _ = kkt_residuals(H, f, res.z, res.lam, lb, ub)
    assert stat <= 1e-6 * np.abs(f).max() and primal == 0.0


def test_daqp_keeps_its_warm_start_across_solves_from_the_unconstrained_minimiser():
    H, f, lb, ub = random_box_qp(1)
    qp = DAQPBackend(H, lb, ub)
    cold = qp.solve_from_unconstrained(qp.unconstrained_minimiser(f)).iterations
    warm = qp.solve_from_unconstrained(qp.unconstrained_minimiser(f * (1 + 1e-4)))
    assert warm.iterations < cold


@pytest.mark.parametrize("name", sorted(BACKENDS))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_unconstrained_minimiser_fails_without_raising(name, bad):
    H, f, lb, ub = random_box_qp(0)
    qp = make_qp(name, H, lb, ub)
    z_bad = qp.unconstrained_minimiser(f)
    z_bad[5] = bad
    res = qp.solve_from_unconstrained(z_bad)
    assert res.status is QPStatus.FAILED and not res.success and res.n_active == 0
    assert qp.solve(f).status is QPStatus.OPTIMAL


def test_osqp_iteration_limit_reports_max_iter_without_raising():
    H, f, lb, ub = random_box_qp(0)
    res = OSQPBackend(H, lb, ub, max_iter=1).solve(f)
    assert res.status is QPStatus.MAX_ITER
    assert not res.success
    assert res.iterations == 1


def test_daqp_iteration_limit_reports_max_iter_without_raising():
    H, f, lb, ub = random_box_qp(0)
    res = DAQPBackend(H, lb, ub, iter_limit=2).solve(f)
    assert res.status is QPStatus.MAX_ITER
    assert not res.success


def test_status_codes_are_positive_for_success_only():
    assert {s for s in QPStatus if s.success} == {QPStatus.OPTIMAL, QPStatus.UNCONSTRAINED}
    assert QPStatus.NOT_SOLVED == 0


@pytest.mark.parametrize(
    "H, message",
    [
        (np.array([[1.0, 0.0], [0.0, -1.0]]), "positive definite"),
        (np.array([[1.0, 2.0], [0.0, 1.0]]), "symmetric"),
        (np.ones((2, 3)), "square"),
    ],
)
def test_a_bad_hessian_is_rejected_at_construction(H, message):
    with pytest.raises(ValueError, match=message):
        DAQPBackend(H, -1.0, 1.0)


def test_unknown_backend_is_rejected_listing_the_valid_ones():
    with pytest.raises(ValueError, match="available: daqp, osqp"):
        make_qp("gurobi", np.eye(2), -1.0, 1.0)


def test_unknown_daqp_setting_is_rejected_listing_the_valid_ones():
    with pytest.raises(ValueError, match="iter_limit"):
        DAQPBackend(np.eye(2), -1.0, 1.0, settings={"iterations": 3})


def test_independent_blocks_finds_the_block_diagonal_structure():
    H = np.zeros((6, 6))
    H[np.ix_([0, 2, 4], [0, 2, 4])] = [[2, 1, 0], [1, 2, 1], [0, 1, 2]]
    H[np.ix_([1, 3], [1, 3])] = [[2, 1], [1, 2]]
    H[5, 5] = 1.0
    blocks = independent_blocks(H)
    assert [b.tolist() for b in blocks] == [[0, 2, 4], [1, 3], [5]]
    # Grouping 3 with 5 forces their blocks together.
    grouped = independent_blocks(H, [np.array([0]), np.array([2]), np.array([4]),
                                     np.array([1]), np.array([3, 5])])  # fmt: skip
    assert [b.tolist() for b in grouped] == [[0, 2, 4], [1, 3, 5]]


def _split_problem(seed: int):
    """A QP with 3 groups of 4 variables, H block diagonal over {g0, g2} and {g1}."""
    rng = np.random.default_rng(seed)
    groups = [np.arange(i, 12, 3) for i in range(3)]  # interleaved, like an MPC's inputs
    H = np.zeros((12, 12))
    for block in ([0, 2], [1]):
        idx = np.concatenate([groups[g] for g in block])
        M = rng.normal(size=(len(idx), len(idx)))
        H[np.ix_(idx, idx)] = M @ M.T + len(idx) * np.eye(len(idx))
    K = rng.normal(size=(12, 5))
    return H, K, groups


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_the_split_qp_gives_the_joint_optimum_block_by_block(backend):
    H, K, groups = _split_problem(4)
    lb, ub = -np.ones(12), np.ones(12)
    opts = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100000} if backend == "osqp" else {}
    split = SplitQP(H, K, lb, ub, groups=groups, backend=backend, options=opts)
    assert [b.tolist() for b in split.blocks] == [
        np.sort(np.concatenate([groups[0], groups[2]])).tolist(),
        groups[1].tolist(),
    ]
    joint = DAQPBackend(H, lb, ub)
    rng = np.random.default_rng(5)
    statuses = set()
    for _ in range(30):
        theta = rng.normal(size=5) * rng.choice([0.05, 3.0])
        status = split.solve(theta)
        statuses.add(status)
        assert status.success and not split.failed
        ref = joint.solve(-(H @ (K @ theta)))  # f = −H z*, the same problem in one piece
        tol = 1e-9 if backend == "daqp" else 1e-6
        assert np.abs(split.solution() - ref.z).max() <= tol
        side = split.active_set()
        if status is QPStatus.UNCONSTRAINED:
            assert np.array_equal(split.solution(), K @ theta) and not side.any()
        else:
            tol = 1e-9 if backend == "daqp" else 1e-5  # the backend's active_tol [1]
            assert np.array_equal(side == 1.0, split.solution() >= ub - tol)
            assert np.array_equal(side == -1.0, split.solution() <= lb + tol)
    assert statuses == {QPStatus.UNCONSTRAINED, QPStatus.OPTIMAL}  # both paths were taken


def test_the_split_qp_falls_back_on_failure_by_clipping_or_shifting():
    H, K, groups = _split_problem(6)
    lb, ub = -np.ones(12), np.ones(12)
    theta = np.full(5, 3.0)
    clip = SplitQP(H, K, lb, ub, groups=groups, options={"iter_limit": 1}, cold_start_guess=False)
    assert clip.solve(theta) == QPStatus.MAX_ITER and clip.failed
    assert np.array_equal(clip.solution(), np.clip(K @ theta, lb, ub))
    shift = SplitQP(
        H, K, lb, ub, groups=groups, fallback="shift", options={"iter_limit": 1},
        cold_start_guess=False,
    )  # fmt: skip
    assert shift.solve(theta) == QPStatus.MAX_ITER  # no plan yet: it clips
    first = shift.solution()
    assert np.array_equal(first, np.clip(K @ theta, lb, ub))
    assert shift.solve(-theta) == QPStatus.MAX_ITER  # now the previous plan, shifted
    for g in groups:  # each group's values one place earlier, the last held
        assert np.array_equal(shift.solution()[g], np.append(first[g][1:], first[g][-1]))


def _beyond_one_bound(seed: int, n: int, coupled: bool):
    """A box QP whose unconstrained optimum lies beyond one bound at every entry.

    ``coupled=False``: a diagonally dominant Hessian with non-negative entries; the gradient
    at the bound, H (z − z*), then has the sign of z − z* everywhere, so the whole plan at
    the bound is the optimum. ``coupled=True``: a random rotation of a spread spectrum, where
    some entries of the optimum typically leave the bound.
    """
    rng = np.random.default_rng(seed)
    if coupled:
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        H = Q @ np.diag(np.logspace(0, 2, n)) @ Q.T
    else:
        W = rng.uniform(0.0, 1.0, (n, n))
        H = 0.5 * (W + W.T) + n * np.eye(n)
    H = 0.5 * (H + H.T)
    lb, ub = -np.ones(n), np.ones(n)
    side = rng.choice([-1.0, 1.0])
    z_unc = side * (1.0 + rng.uniform(0.01, 3.0, n))  # beyond ub (side +1) or lb (−1)
    return H, z_unc, lb, ub, side


@pytest.mark.parametrize("groups", ["one run", "two runs"])
def test_a_plan_wholly_beyond_one_bound_gets_the_solvers_optimum_with_or_without_a_call(groups):
    n = 12
    runs = [np.arange(n)] if groups == "one run" else [np.arange(0, n, 2), np.arange(1, n, 2)]
    taken = {True: 0, False: 0}
    for seed in range(40):
        H, z_unc, lb, ub, side = _beyond_one_bound(seed, n, coupled=seed % 2 == 1)
        K = np.diag(z_unc)  # θ = 1: z* = K θ is the constructed optimum
        theta = np.ones(n)
        fast = SplitQP(H, K, lb, ub, groups=runs)
        slow = SplitQP(H, K, lb, ub, groups=runs, saturated_shortcut=False)
        assert len(fast.blocks) == 1  # coupled by H: the runs share one block
        assert fast.solve(theta) is QPStatus.OPTIMAL is slow.solve(theta)
        ref = DAQPBackend(H, lb, ub).solve(-(H @ z_unc))  # the problem given by f, one piece
        assert slow.called and np.abs(slow.solution() - ref.z).max() <= 1e-12
        assert np.abs(fast.solution() - ref.z).max() <= 1e-9
        taken[not fast.called] += 1
        if not fast.called:
            # Proved saturated: every entry exactly at the violated bound, all of them active,
            # the multipliers (the solver's) of the bound's sign.
            assert np.array_equal(fast.solution(), ub if side > 0 else lb)
            assert fast.iterations == 0 and fast.active_bounds() == n
            assert np.array_equal(fast.active_set(), np.full(n, side))
            assert np.all(side * ref.lam >= -1e-9)
        else:
            # Not all at the bound: the solver found entries off it.
            assert np.any(np.abs(ref.z - (ub if side > 0 else lb)) > 1e-9)
    assert taken[True] >= 10 and taken[False] >= 10, taken  # both outcomes were exercised


def test_the_saturated_shortcut_is_off_without_the_unconstrained_one():
    H, z_unc, lb, ub, _ = _beyond_one_bound(0, 8, coupled=False)
    qp = SplitQP(H, np.diag(z_unc), lb, ub, shortcut=False)
    qp.solve(np.ones(8))
    assert qp.called and qp.iterations >= 1
