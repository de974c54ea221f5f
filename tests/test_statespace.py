"""python-control interoperability: the exported systems against python-control's own tools.

The references are python-control's: ``sample_system(method="euler")`` for the project's
discretisation (G = I + A Ts, H = B Ts, eq. 6), ``acker`` for the ESO's bandwidth design (every
observer pole at exp(−w_o Ts)) and ``dlqe`` for its Kalman design (the DARE).
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.eso import ESO
from trms_sim.model import OPERATING_POINT, nominal_model
from trms_sim.params import TABLE1
from trms_sim.plant import Plant

ROOT = Path(__file__).resolve().parent.parent
TS = 0.002  # a control period of two physics steps [s]


@pytest.fixture(scope="module")
def ct():
    """python-control, imported by the tests that use it (a skip without the extra).

    Not imported at the top: collecting the suite imports every test module in every worker,
    and python-control (with the scipy.signal and matplotlib.pyplot it imports) costs about
    2 s of CPU per process.
    """
    return pytest.importorskip(
        "control", reason="needs the control extra: pip install -e '.[control]'"
    )


def _names(sys_):
    return list(sys_.state_labels), list(sys_.input_labels), list(sys_.output_labels)


def test_the_nominal_model_exports_as_a_continuous_statespace_with_the_papers_names(ct):
    nom = nominal_model(TABLE1, Ts=TS)
    sys_c = nom.to_statespace()
    assert isinstance(sys_c, ct.StateSpace) and sys_c.isctime(strict=True)
    assert _names(sys_c) == (["x1", "x2", "x3", "x4"], ["u1", "u2"], ["x1", "x2"])
    np.testing.assert_array_equal(sys_c.A, nom.A)
    np.testing.assert_array_equal(sys_c.B, nom.B)
    np.testing.assert_array_equal(sys_c.C, nom.C)
    np.testing.assert_array_equal(sys_c.D, np.zeros((2, 2)))


def test_the_discrete_export_is_g_and_h_which_is_python_controls_euler_sampling(ct):
    nom = nominal_model(TABLE1, Ts=TS)
    sys_d = nom.to_statespace(discrete=True)
    assert sys_d.isdtime(strict=True) and sys_d.dt == TS
    assert _names(sys_d) == (["x1", "x2", "x3", "x4"], ["u1", "u2"], ["x1", "x2"])
    np.testing.assert_array_equal(sys_d.A, nom.G)
    np.testing.assert_array_equal(sys_d.B, nom.H)
    euler = ct.sample_system(nom.to_statespace(), TS, method="euler")
    np.testing.assert_allclose(sys_d.A, euler.A, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sys_d.B, euler.B, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sys_d.C, euler.C, rtol=0, atol=0)
    assert _names(euler) == _names(sys_d)
    # The test can tell the methods apart: the exact (ZOH) sampling is another system.
    zoh = ct.sample_system(nom.to_statespace(), TS, method="zoh")
    assert np.max(np.abs(zoh.B - nom.H)) > 1e-6


def test_the_plants_linearisation_exports_and_still_unpacks_as_a_and_b(ct):
    plant = Plant()
    lin = plant.linearize(OPERATING_POINT, np.zeros(2))
    A, B = lin
    assert A is lin.A and B is lin.B
    np.testing.assert_array_equal(lin.x, OPERATING_POINT)
    assert lin.Ts == plant.timestep
    sys_c = lin.to_statespace()
    assert _names(sys_c) == (["x1", "x2", "x3", "x4"], ["u1", "u2"], ["x1", "x2"])
    np.testing.assert_array_equal(sys_c.A, A)
    np.testing.assert_array_equal(sys_c.B, B)
    sys_d = lin.to_statespace(discrete=True, Ts=TS)
    euler = ct.sample_system(sys_c, TS, method="euler")
    assert sys_d.dt == TS
    np.testing.assert_allclose(sys_d.A, euler.A, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sys_d.B, euler.B, rtol=0, atol=1e-15)
    assert lin.to_statespace(discrete=True).dt == plant.timestep
    again = pickle.loads(pickle.dumps(lin))
    np.testing.assert_array_equal(again.A, A)
    assert again.Ts == lin.Ts
    with pytest.raises(ValueError, match="Ts"):
        lin.to_statespace(discrete=True, Ts=0.0)


def _augmented(nom):
    """The ESO's z = [x; d] model, built from the python-control export (not from eso.py)."""
    sys_d = nom.to_statespace(discrete=True)
    A_a = np.block([[sys_d.A, nom.B_dd], [np.zeros((2, 4)), np.eye(2)]])
    C_a = np.hstack([sys_d.C, np.zeros((2, 2))])
    return A_a, C_a


# The two decoupled axes of the TRMS design model: (x1, x3, d1) read by y1, (x2, x4, d2) by y2.
AXES = [([0, 2, 4], 0), ([1, 3, 5], 1)]


@pytest.mark.parametrize("bandwidth_rad_s", [20.0, 40.0, 80.0])
def test_ackermanns_formula_in_python_control_gives_the_esos_bandwidth_gain(bandwidth_rad_s, ct):
    nom = nominal_model(TABLE1, Ts=TS)
    eso = ESO.from_nominal(nom, design="bandwidth", bandwidth_rad_s=bandwidth_rad_s)
    A_a, C_a = _augmented(nom)
    pole = np.exp(-bandwidth_rad_s * TS)
    L = np.zeros((6, 2))
    for idx, out in AXES:
        # Observer gain by duality: acker on (Aᵀ, cᵀ) places the poles of A − l c.
        l_axis = ct.acker(A_a[np.ix_(idx, idx)].T, C_a[out, idx].reshape(-1, 1), [pole] * 3)
        L[idx, out] = np.asarray(l_axis).ravel()
    np.testing.assert_allclose(eso.L, L, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.sort(np.abs(eso.error_eigenvalues)), pole, rtol=0, atol=1e-4)


def test_python_controls_dlqe_gives_the_esos_kalman_gain(ct):
    nom = nominal_model(TABLE1, Ts=TS)
    qx, qd, rv = (1e-5, 1e-5, 1e-3, 1e-3), (0.05, 0.08), (1e-4, 2e-4)
    eso = ESO.from_nominal(
        nom,
        design="kalman",
        state_noise_std=qx,
        disturbance_noise_std=qd,
        measurement_noise_std=rv,
    )
    A_a, C_a = _augmented(nom)
    QN = np.diag(np.concatenate([qx, qd]) ** 2)
    RN = np.diag(np.asarray(rv) ** 2)
    L, P, E = ct.dlqe(A_a, np.eye(6), C_a, QN, RN)
    # python-control's dlqe returns the predictor gain of x̂⁺ = A x̂ + B u + L (y − C x̂), the
    # paper's form: the ESO's L; its filter gain is M = A_a⁻¹ L.
    np.testing.assert_allclose(eso.L, L, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(eso.M, np.linalg.solve(A_a, L), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(
        np.sort_complex(eso.error_eigenvalues), np.sort_complex(E), rtol=0, atol=1e-9
    )


def test_without_python_control_the_export_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)  # `import control` now raises ImportError
    nom = nominal_model(TABLE1)
    with pytest.raises(ImportError, match=r"pip install trms-sim\[control\]"):
        nom.to_statespace()
    with pytest.raises(ImportError, match=r"pip install trms-sim\[control\]"):
        Plant().linearize(OPERATING_POINT, np.zeros(2)).to_statespace()


def test_the_core_imports_none_of_the_optional_integrations():
    code = (
        "import sys\n"
        "import trms_sim.cli, trms_sim.experiment, trms_sim.plant, trms_sim.model\n"
        "import trms_sim.statespace, trms_sim.view, trms_sim.loop, trms_sim.sweep\n"
        "bad = [m for m in ('control', 'gymnasium', 'playwright') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_the_rig_linearisation_exports_with_rotor_speed_states_and_voltage_inputs(ct):
    from trms_sim.plant import Plant
    from trms_sim.rig import RigConfig

    plant = Plant("trms_rig", rig=RigConfig())
    lin = plant.linearize(np.zeros(4), np.array([1.0, 2.0]))
    sys = lin.to_statespace()
    assert sys.nstates == 6
    assert list(sys.state_labels) == ["x1", "x2", "x3", "x4", "omega1", "omega2"]
    assert list(sys.input_labels) == ["v1", "v2"]
    np.testing.assert_array_equal(sys.A, lin.A)
    np.testing.assert_array_equal(sys.B, lin.B)


@pytest.mark.parametrize("model", ["trms", "trms_rig"])
def test_zoh_is_bit_for_bit_scipys_cont2discrete_and_python_controls_zoh_sampling(model, ct):
    import scipy.signal

    from trms_sim.design import PlantDesign
    from trms_sim.model import zoh

    design = PlantDesign(model)
    x, u = design.trim(np.array([0.1, -0.2]))
    A, B = design.linearize(x, u)
    B = np.hstack([B, np.eye(A.shape[0])[:, 2:4]])  # the inputs and the disturbance columns
    C = np.eye(A.shape[0])[:2]
    G, H = zoh(A, B, TS)
    G_ref, H_ref, *_ = scipy.signal.cont2discrete((A, B, C, np.zeros((2, B.shape[1]))), TS)
    np.testing.assert_array_equal(G, G_ref)  # the controllers' designs stay bit-identical
    np.testing.assert_array_equal(H, H_ref)
    d = ct.sample_system(ct.ss(A, B, C, 0), TS, method="zoh")
    np.testing.assert_allclose(G, d.A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(H, d.B, rtol=1e-12, atol=1e-15)
