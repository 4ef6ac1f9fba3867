"""The direct Clarabel backend against the cvxpy reference (no rclpy)."""

import dataclasses

import clarabel
from datasets import concentrated_data, paper_protocol_data
from dc_common.validation import psd_sqrt
from dc_designer.core.certificate import certify
from dc_designer.core.design import hull_of_models, model_vertices
from dc_designer.core.moments import data_statistics
from dc_designer.core.scope import fixed_gain_lyapunov
from dc_designer.core.sdp import backend_names, clarabel_backend, solve_spec
from dc_designer.core.sdp.conic import smat, svec, svec_indices
from dc_designer.core.sdp.spec import SdpSpec
from dc_plant.model.models import make_model
import numpy as np
import pytest
import scipy.sparse as sp

build_conic = clarabel_backend.build_conic
solve_spec_clarabel = clarabel_backend.solve


def random_spec(seed, n_x, n_u, n_vertices, formulation, gamma=0.0, z1_block='paper',
                slack_penalty=None, spread=0.03, assembly='reduced'):
    """
    Return a random spec whose vertices scatter by ``spread`` around a nominal model.

    The nominal ``A0`` has spectral radius 0.9 and ``B0`` is Gaussian, so small spreads
    give feasible strict problems and large ones make the slacks of a soft problem bite.
    """
    rng = np.random.default_rng(seed)
    A0 = rng.normal(size=(n_x, n_x))
    A0 *= 0.9 / np.max(np.abs(np.linalg.eigvals(A0)))
    B0 = rng.normal(size=(n_x, n_u))
    A = A0 + spread * rng.normal(size=(n_vertices, n_x, n_x))
    B = B0 + spread * rng.normal(size=(n_vertices, n_x, n_u))
    Q = np.diag(rng.uniform(0.5, 2.0, n_x))
    R = np.diag(rng.uniform(0.5, 2.0, n_u))
    V = 0.05 * np.eye(n_u)
    W = 0.1 * np.eye(n_x)
    stats = data_statistics(rng.normal(size=(80, n_x)) * 0.3, rng.normal(size=(80, n_u)) * 0.3)
    return SdpSpec(formulation=formulation, A=A, B=B, Q=Q, R=R, V=V, W=W, gamma=gamma,
                   stats=stats, z1_block=z1_block, slack_penalty=slack_penalty,
                   assembly=assembly)


def _cases():
    """Return the parameter sets of the agreement test (deterministic)."""
    cases = []
    seed = 0
    for n_x in (2, 3):
        for n_u in (1, 2):
            shape = {'n_x': n_x, 'n_u': n_u}
            variants = [{'formulation': 'lqr', 'n_vertices': 1},
                        {'formulation': 'robust', 'n_vertices': 7},
                        {'formulation': 'robust', 'n_vertices': 40},
                        {'formulation': 'robust', 'n_vertices': 12, 'slack_penalty': 10.0,
                         'spread': 0.4}]
            for gamma in (0.0, 1.0, 10.0):
                for z1_block in ('paper', 'published'):
                    variants.append({'formulation': 'dc', 'n_vertices': 3 + 7 * int(gamma > 0),
                                     'gamma': gamma, 'z1_block': z1_block})
            variants.append({'formulation': 'dc', 'n_vertices': 25, 'gamma': 10.0,
                             'slack_penalty': 1.0, 'spread': 0.4})
            for variant in variants:
                seed += 1
                for assembly in ('reduced', 'literal'):
                    cases.append({**shape, 'seed': seed, **variant, 'assembly': assembly})
    return cases


def _case_id(case):
    """Return a readable test id."""
    return '%(formulation)s-nx%(n_x)d-nu%(n_u)d-m%(n_vertices)d-s%(seed)d' % case + ''.join(
        '-%s=%s' % (key, case[key])
        for key in ('gamma', 'z1_block', 'slack_penalty', 'assembly') if key in case)


def gain(solution):
    """Return ``K = L Sigma^-1`` of a solution."""
    return solution.L @ np.linalg.inv(solution.Sigma)


@pytest.mark.parametrize('case', _cases(), ids=_case_id)
def test_backends_agree_on_random_feasible_problems(case):
    spec = random_spec(**case)
    reference = solve_spec(spec, backend='cvxpy')
    direct = solve_spec(spec, backend='clarabel')
    assert reference.status == 'optimal', 'test problem must be feasible'
    assert direct.status == 'optimal'
    assert direct.stats.backend == 'clarabel' and direct.stats.solver == 'CLARABEL'
    assert reference.stats.backend == 'cvxpy'
    assert direct.stats.iterations > 0 and direct.stats.solver_time_s > 0
    # A reduced solve that stalls is repeated in the literal statement (and says so).
    used = 'literal' if direct.stats.fallback is not None else spec.assembly
    assert direct.stats.assembly == used
    assert (direct.stats.cost_scale == 1.0) == (used == 'literal')
    assert direct.iterate is None
    np.testing.assert_allclose(gain(direct), gain(reference), rtol=0, atol=1e-4)
    assert direct.objective == pytest.approx(reference.objective, rel=1e-6)
    np.testing.assert_allclose(direct.Sigma, direct.Sigma.T, atol=0)
    verdicts = [certify(gain(solution), solution.Sigma, spec.A, spec.B, spec.V, spec.W)
                .certified for solution in (reference, direct)]
    assert verdicts[0] == verdicts[1]
    if spec.slack_penalty is None:
        assert direct.slacks is None
    else:
        assert direct.slacks.shape == (spec.n_vertices,) and np.all(direct.slacks >= 0)
        # The slacks are weakly determined: tightening the reference's own tolerances from
        # 1e-9 to 1e-11 moves them by up to 2e-5 (measured), so 1e-4, as for K. The literal
        # assembly follows cvxpy's path exactly and agrees to ~1e-10 here.
        np.testing.assert_allclose(direct.slacks, reference.slacks,
                                   atol=1e-4 if spec.assembly == 'reduced' else 1e-6)
        assert np.max(direct.slacks) > 1e-3, 'spread chosen so that some slack is active'


def test_gamma_zero_dc_equals_robust():
    robust = solve_spec_clarabel(random_spec(5, 3, 2, 9, 'robust'))
    dc = solve_spec_clarabel(random_spec(5, 3, 2, 9, 'dc', gamma=0.0))
    np.testing.assert_allclose(gain(dc), gain(robust), atol=1e-9)
    assert dc.objective == pytest.approx(robust.objective, rel=1e-12)


@pytest.mark.parametrize('size', [1, 2, 3, 5])
def test_svec_convention_matches_clarabel(size):
    # min t s.t. C + t I >= 0 has t* = -lambda_min(C); a wrong order or scaling of the
    # triangle hands Clarabel another matrix with another smallest eigenvalue.
    rng = np.random.default_rng(size)
    C = rng.normal(size=(size, size))
    C = C + C.T
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(sp.csc_matrix((1, 1)), np.ones(1),
                                    sp.csc_matrix(-svec(np.eye(size))[:, None]), svec(C),
                                    [clarabel.PSDTriangleConeT(size)], settings)
    solution = solver.solve()
    assert str(solution.status) == 'Solved'
    assert solution.x[0] == pytest.approx(-np.linalg.eigvalsh(C)[0], abs=1e-7)
    rows, cols, scale = svec_indices(size)
    assert list(zip(rows[:3], cols[:3])) == [(0, 0), (0, 1), (1, 1)][:rows.size]
    np.testing.assert_allclose(smat(svec(C), size), C, atol=1e-15)
    X = rng.normal(size=(size, size))
    X = X + X.T
    assert svec(X) @ svec(C) == pytest.approx(np.trace(X @ C))


@pytest.mark.parametrize('assembly', ['literal', 'reduced'])
def test_conic_rows_reproduce_the_vertex_and_z0_lmis(assembly):
    # s = b - A x at an arbitrary point must equal svec of the LMI matrices of sdp.py
    # (literal) or of their Schur complements in the identity block (reduced).
    spec = random_spec(3, 3, 2, 4, 'robust', slack_penalty=2.0, assembly=assembly)
    conic = build_conic(spec)
    layout = conic.layout
    rng = np.random.default_rng(0)
    x = rng.normal(size=layout.size)
    n_x, n_u = spec.n_x, spec.n_u
    upper = np.triu_indices(n_x)
    Sigma = np.zeros((n_x, n_x))
    Sigma[upper] = x[layout.columns('Sigma')]
    Sigma = Sigma + np.triu(Sigma, 1).T
    L = x[layout.columns('L')].reshape(n_u, n_x)
    Z0 = np.zeros((n_u, n_u))
    Z0[np.triu_indices(n_u)] = x[layout.columns('Z0')]
    Z0 = Z0 + np.triu(Z0, 1).T
    slacks = x[layout.columns('slack')]
    s = conic.b - conic.A @ x
    V_sqrt = psd_sqrt(spec.V)
    expected = [slacks, svec(Sigma - spec.sigma_min * np.eye(n_x)), svec(Sigma - spec.W),
                svec(np.block([[Z0, L], [L.T, Sigma]]))]
    for A_i, B_i, s_i in zip(spec.A, spec.B, slacks):
        AB = A_i @ Sigma + B_i @ L
        if assembly == 'literal':
            expected.append(svec(np.block([
                [Sigma - spec.W + s_i * np.eye(n_x), AB, B_i @ V_sqrt],
                [AB.T, Sigma, np.zeros((n_x, n_u))],
                [(B_i @ V_sqrt).T, np.zeros((n_u, n_x)), np.eye(n_u)]])))
        else:
            expected.append(svec(np.block([
                [Sigma - spec.W - B_i @ spec.V @ B_i.T + s_i * np.eye(n_x), AB],
                [AB.T, Sigma]])))
    np.testing.assert_allclose(s, np.concatenate(expected), atol=1e-12)
    vertex_dim = 36 if assembly == 'literal' else 21
    dims = [spec.n_vertices, 6, 6, 15] + [vertex_dim] * spec.n_vertices
    assert s.size == sum(dims) and len(conic.cones) == 3 + 1 + spec.n_vertices


def test_reduced_assembly_needs_fewer_iterations_on_the_bench_problem():
    # The bench's 40-vertex DC problem (concentrated data: DC weights ~1e3): the reduced
    # statement and the scaled cost cut the interior-point iterations, same optimum.
    model = make_model('paper_example')
    X, U = concentrated_data()
    A, B = model_vertices(model, X, U, 'dc')
    indices = hull_of_models(A, B)
    solutions = {}
    for assembly in ('literal', 'reduced'):
        spec = SdpSpec(formulation='dc', A=A[indices], B=B[indices], Q=model.Q, R=model.R,
                       V=model.V, W=model.W, gamma=10.0, stats=data_statistics(X, U),
                       assembly=assembly)
        solutions[assembly] = solve_spec_clarabel(spec)
        assert solutions[assembly].status == 'optimal'
    literal, reduced = solutions['literal'], solutions['reduced']
    assert reduced.stats.iterations < literal.stats.iterations
    np.testing.assert_allclose(gain(reduced), gain(literal), atol=1e-4)
    assert reduced.objective == pytest.approx(literal.objective, rel=1e-6)


def paper_protocol_spec(formulation, gamma=0.0, slack_penalty=None):
    """Return the paper example's spec on its own 500-point grid (strictly infeasible)."""
    model = make_model('paper_example')
    X, U = paper_protocol_data(seed=1)
    A, B = model_vertices(model, X, U, formulation)
    indices = hull_of_models(A, B)
    return SdpSpec(formulation=formulation, A=A[indices], B=B[indices], Q=model.Q, R=model.R,
                   V=model.V, W=model.W, gamma=gamma, stats=data_statistics(X, U),
                   slack_penalty=slack_penalty)


@pytest.mark.parametrize('formulation, gamma', [('robust', 0.0), ('dc', 10.0)])
def test_infeasible_paper_grid_reports_infeasible_with_iterate(formulation, gamma):
    spec = paper_protocol_spec(formulation, gamma)
    reference = solve_spec(spec, backend='cvxpy')
    direct = solve_spec_clarabel(spec)
    for solution in (reference, direct):
        assert solution.status == 'infeasible'
        assert solution.Sigma is None and solution.L is None and solution.objective is None
    assert direct.solver_status in ('PrimalInfeasible', 'AlmostPrimalInfeasible')
    iterate = direct.iterate
    assert iterate.Sigma.shape == (2, 2) and iterate.L.shape == (1, 2)
    assert np.all(np.isfinite(iterate.Sigma)) and np.all(np.isfinite(iterate.L))


def test_soft_problem_on_the_infeasible_grid_agrees():
    spec = paper_protocol_spec('dc', 10.0, slack_penalty=10.0)
    reference = solve_spec(spec, backend='cvxpy')
    direct = solve_spec_clarabel(spec)
    assert reference.status == direct.status == 'optimal'
    np.testing.assert_allclose(gain(direct), gain(reference), atol=1e-4)
    assert direct.objective == pytest.approx(reference.objective, rel=1e-6)
    assert np.max(direct.slacks) > 0.01


def test_bad_arguments_raise_naming_the_field():
    spec = random_spec(1, 2, 1, 2, 'robust')
    with pytest.raises(ValueError, match='solver_options'):
        solve_spec_clarabel(spec, {'no_such_setting': 1})
    with pytest.raises(ValueError, match="backend: expected one of 'clarabel', 'cvxpy'"):
        solve_spec(spec, backend='mosek')
    for field, value, message in (('formulation', 'h2', 'formulation'),
                                  ('stats', None, 'stats'), ('z1_block', 'x', 'z1_block'),
                                  ('assembly', 'dense', 'assembly')):
        bad = dataclasses.replace(random_spec(1, 2, 1, 2, 'dc', gamma=1.0), **{field: value})
        for backend in backend_names():
            with pytest.raises(ValueError, match=message):
                solve_spec(bad, backend=backend)


def stall_case():
    """Return seed 14 of the agreement cases: its reduced statement stalls near 7e-9."""
    case = [case for case in _cases()
            if case['seed'] == 14 and case['assembly'] == 'reduced'][0]
    return random_spec(**case)


# A target no double-precision solve reaches, so the solver stops where it stalls.
UNREACHABLE_TARGET = {'tol_feas': 1e-14, 'tol_gap_abs': 1e-14, 'tol_gap_rel': 1e-14}


def test_a_stall_past_the_required_accuracy_is_optimal():
    spec = stall_case()
    stalled = solve_spec_clarabel(spec, UNREACHABLE_TARGET)
    assert stalled.solver_status == 'AlmostSolved' and stalled.status == 'optimal'
    assert stalled.stats.fallback is None and stalled.stats.assembly == 'reduced'
    for backend in backend_names():
        solved = solve_spec(spec, backend=backend)
        assert solved.status == 'optimal'
        np.testing.assert_allclose(gain(stalled), gain(solved), atol=1e-4)
        assert stalled.objective == pytest.approx(solved.objective, rel=1e-6)


def test_a_stall_short_of_the_required_accuracy_is_repeated_in_the_literal_statement():
    # Required as tight as the target: the reduced statement stalls short of it and the
    # literal one is tried; it stalls too, and its answer (no gain) is the one returned.
    required = {'reduced_' + name: value for name, value in UNREACHABLE_TARGET.items()}
    spec = stall_case()
    first = clarabel_backend._solve_once(spec, dict(UNREACHABLE_TARGET, **required))
    assert first.solver_status in clarabel_backend.FALLBACK_SOLVER_STATUSES
    solution = solve_spec_clarabel(spec, dict(UNREACHABLE_TARGET, **required))
    assert solution.stats.fallback.solver_status == first.solver_status
    assert solution.stats.to_json_dict()['fallback']['from'] == 'reduced'
    assert solution.stats.assembly == 'literal'
    assert solution.status != 'optimal' and solution.Sigma is None
    assert solution.solve_time_s > solution.stats.solver_time_s


def test_solver_options_reach_clarabel():
    spec = random_spec(2, 3, 2, 10, 'dc', gamma=1.0)
    limited = solve_spec_clarabel(spec, {'max_iter': 2})
    assert limited.status == 'solver_error' and limited.solver_status == 'MaxIterations'
    assert limited.Sigma is None and limited.stats.iterations == 2
    assert limited.iterate is not None


def test_fixed_gain_lyapunov_backends_agree():
    # The direct assembly of the fixed-gain certificate LMI against its cvxpy statement:
    # same verdict on every case, the same Sigma where one exists; both kinds occur.
    model = make_model('paper_example')
    rng = np.random.default_rng(0)
    verdicts = []
    for _ in range(30):
        n = int(rng.integers(3, 30))
        X = rng.normal(size=(n, 2)) * rng.choice([0.1, 0.3, 0.6])
        U = rng.normal(size=(n, 1)) * 0.3
        A, B = model.jacobians(X, U)
        K = np.array([[-0.1, -1.5]]) + 0.3 * rng.normal(size=(1, 2))
        weights = (model.Q, model.R, model.V, model.W)
        direct, reference = (fixed_gain_lyapunov(K, A, B, weights, 1e-6, backend=backend)
                             for backend in ('clarabel', 'cvxpy'))
        assert (direct is None) == (reference is None)
        verdicts.append(direct is not None)
        if direct is not None:
            np.testing.assert_allclose(direct[0], reference[0], rtol=1e-4,
                                       atol=1e-4 * np.abs(reference[0]).max())
            assert certify(K, direct[0], A, B, model.V, model.W).certified
    assert 0 < sum(verdicts) < len(verdicts), 'both feasible and infeasible cases'
