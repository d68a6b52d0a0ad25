"""The impenetrability penalty against hand-computed values."""

import pytest
import torch

from pgnn.modules import losses


def _batch():
    """Three samples whose J_c picks q̈[:3], normal +z, so s = q̈[2] (+ J̇q̇_z)."""
    jc = torch.zeros(3, 3, 7)
    jc[:, 0, 0] = jc[:, 1, 1] = jc[:, 2, 2] = 1.0
    u = torch.tensor([[0.0, 0.0, 1.0]] * 3)
    qdd = torch.zeros(3, 7)
    qdd[:, 2] = torch.tensor([-5.0, 2.0, -3.0])  # free (would violate), satisfied, violating
    qdd[:, 0] = 7.0  # tangential acceleration: must not matter
    phi = torch.tensor([0.0, 1.0, 1.0])
    jdot_qd = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [9.0, 0.0, 1.0]])
    return dict(qdd=qdd, u=u, jc=jc, phi=phi, jdot_qd=jdot_qd)


def test_contact_acceleration_is_normal_component():
    b = _batch()
    s = losses.contact_acceleration(qdd=b["qdd"], u=b["u"], jc=b["jc"])
    assert s.tolist() == [-5.0, 2.0, -3.0]


def test_hinge_and_squared_hinge_values():
    b = _batch()
    # mean over the 2 in-contact samples: (0 + 3) / 2; the free sample's -5 is ignored
    assert losses.impenetrability(**b).item() == pytest.approx(1.5)
    assert losses.impenetrability(**b, penalty="squared_hinge").item() == pytest.approx(4.5)


def test_free_and_satisfied_samples_give_zero():
    b = _batch()
    for key in ("qdd", "u", "jc", "phi", "jdot_qd"):
        b[key] = b[key][:2]  # free sample + satisfied contact sample
    assert losses.impenetrability(**b).item() == 0.0


def test_no_contact_sample_is_zero_not_nan():
    b = _batch()
    b["phi"] = torch.zeros(3)
    b["qdd"] = b["qdd"].clone().requires_grad_(True)
    loss = losses.impenetrability(**b)
    loss.backward()
    assert loss.item() == 0.0
    assert torch.isfinite(b["qdd"].grad).all() and (b["qdd"].grad == 0).all()


def test_gradient_step_raises_s_of_violating_sample():
    b = _batch()
    qdd = b["qdd"].clone().requires_grad_(True)
    loss = losses.impenetrability(**{**b, "qdd": qdd})
    loss.backward()
    # d loss / d q̈_z of the violating sample = -1 / (number of contact samples)
    assert qdd.grad[2, 2].item() == pytest.approx(-0.5)
    assert qdd.grad[:2].abs().sum() == 0  # free and satisfied samples get no gradient
    stepped = qdd.detach() - 0.1 * qdd.grad
    s_before = losses.contact_acceleration(qdd=b["qdd"], u=b["u"], jc=b["jc"])
    s_after = losses.contact_acceleration(qdd=stepped, u=b["u"], jc=b["jc"])
    assert s_after[2] > s_before[2]


def test_second_order_adds_jdot_qd_term():
    b = _batch()
    s = losses.contact_acceleration(qdd=b["qdd"], u=b["u"], jc=b["jc"], jdot_qd=b["jdot_qd"])
    assert s.tolist() == [-5.0, 2.0, -2.0]  # u . (J q̈ + J̇q̇) = -3 + 1; the x component 9 is tangential
    assert losses.impenetrability(**b, second_order=True).item() == pytest.approx(1.0)
    assert losses.impenetrability(**b, second_order=False).item() == pytest.approx(1.5)


def test_violation_sums():
    b = _batch()
    s = losses.contact_acceleration(qdd=b["qdd"], u=b["u"], jc=b["jc"])
    assert losses.violation_sums(s, phi=b["phi"]).tolist() == [2.0, 1.0, 3.0]


def test_unknown_penalty_kind():
    with pytest.raises(ValueError, match="squared_hinge"):
        losses.impenetrability(**_batch(), penalty="l2")


def test_the_training_loss_penalises_de_standardised_predictions_and_its_gradient_flows_through_the_normaliser():
    """loss_terms on a standardised prediction z: q̈ = z·σ + μ, L_IMP = relu(-uᵀJ_c q̈) on the violating sample.

    By hand: d(λ L_IMP)/dz_j = -λ/2 · (J_cᵀu)_j · σ_j on the violating in-contact sample (2 in contact),
    0 on the others; d(MSE)/dz = 2 (z - y) / (B n).
    """
    from pgnn.modules.member_step import Variants, loss_terms

    b = _batch()
    sigma = torch.tensor([1.0, 2.0, 4.0, 1.0, 1.0, 1.0, 1.0])
    mu = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    z = ((b["qdd"] - mu) / sigma).unsqueeze(0).requires_grad_(True)  # (K=1, B=3, n=7)
    y = torch.zeros(1, 3, 7)
    batch = {"y": y, **{k: b[k].unsqueeze(0) for k in ("u", "jc", "phi", "jdot_qd")}}
    lam = 10.0
    members = {
        "lambda_imp": torch.tensor([lam]),
        "use_penalty": torch.tensor([True]),
        "squared_hinge": torch.tensor([False]),
        "second_order": torch.tensor([False]),
    }
    terms = loss_terms(z, batch, members, mu, sigma, Variants(penalty=True, squared_hinge=False, second_order=False))
    assert float(terms["l_imp"][0]) == pytest.approx(1.5)  # (0 + 3) / 2 in physical units, m/s²
    terms["loss"].sum().backward()
    expected = 2 * z.detach() / z.numel()
    expected[0, 2, 2] += -lam / 2 * 1.0 * sigma[2]  # J_cᵀu = e_2 for the violating sample 2
    torch.testing.assert_close(z.grad, expected)


def test_projection_against_a_hand_computed_case():
    """J_c picks q̈[:3], u = +z, so a = e_2 and s = q̈_2. Mass metric with M⁻¹a = (0, 0.5, 2, 0...):
    aᵀM⁻¹a = 2; the violating sample (s = -3) moves by M⁻¹a · (margin + 3) / 2 and ends at s = margin."""
    b = _batch()
    direction = torch.zeros(3, 7)
    direction[:, 1], direction[:, 2] = 0.5, 2.0
    out = losses.project_onto_contact(
        qdd=b["qdd"], u=b["u"], jc=b["jc"], phi=b["phi"], direction=direction, margin=0.01
    )
    expected = b["qdd"].clone()
    expected[2, 1] += 0.5 * 3.01 / 2
    expected[2, 2] += 2.0 * 3.01 / 2  # -3 + 3.01 = 0.01
    torch.testing.assert_close(out, expected)  # free sample 0 (s = -5) and satisfied sample 1 untouched
    s = losses.contact_acceleration(qdd=out, u=b["u"], jc=b["jc"])
    assert float(s[2]) == pytest.approx(0.01)
