"""λ schedules: values at chosen epochs, validation, configs and each member's λ in the module."""

import hydra
import pytest
from hydra import compose, initialize

from pgnn.errors import ConfigError
from pgnn.modules.lambda_rules import Cold, Constant, Warm
from pgnn.modules.member_group import MemberGroup
from pgnn.modules.member_settings import MemberSpec
from pgnn.training import schedule_params


def test_constant():
    sched = Constant(value=50.0)
    assert [sched(e) for e in (0, 1, 19, 500)] == [50.0] * 4


def test_warm_decays_to_floor():
    sched = Warm(start=500.0, floor=50.0, gamma=0.9)
    assert sched(0) == 500.0
    assert sched(1) == pytest.approx(450.0)
    assert sched(10) == pytest.approx(500.0 * 0.9**10)  # 174.3
    assert sched(22) == 50.0  # 500 * 0.9^22 = 49.2 < floor
    assert sched(1000) == 50.0
    values = [sched(e) for e in range(40)]
    assert values == sorted(values, reverse=True)


def test_cold_off_then_ramp_then_constant():
    sched = Cold(value=50.0, off_epochs=10, ramp_epochs=10)
    assert [sched(e) for e in (0, 9)] == [0.0, 0.0]
    assert sched(10) == pytest.approx(5.0)
    assert sched(14) == pytest.approx(25.0)
    assert sched(19) == pytest.approx(50.0)
    assert sched(100) == 50.0
    assert Cold(value=50.0, off_epochs=3, ramp_epochs=0)(3) == 50.0


@pytest.mark.parametrize(
    "make, key",
    [
        (lambda: Constant(value=-1.0), "lambda_schedule.value"),
        (lambda: Warm(start=10.0, floor=-1.0), "lambda_schedule.floor"),
        (lambda: Warm(start=10.0, floor=50.0), "lambda_schedule.floor"),
        (lambda: Warm(gamma=1.5), "lambda_schedule.gamma"),
        (lambda: Cold(off_epochs=-2), "lambda_schedule.off_epochs"),
        (lambda: Constant(value=float("nan")), "lambda_schedule.value"),
    ],
)
def test_invalid_parameters_name_the_key(make, key):
    with pytest.raises(ConfigError, match=key):
        make()


@pytest.mark.parametrize("name, at_0, at_30", [("constant", 50.0, 50.0), ("warm", 500.0, 50.0), ("cold", 0.0, 50.0)])
def test_configs_instantiate(name, at_0, at_30):
    with initialize(version_base="1.3", config_path="../conf"):
        cfg = compose("train", overrides=[f"lambda_schedule={name}"])
    assert cfg.lambda_schedule.name == name
    sched = hydra.utils.instantiate(schedule_params(cfg))
    assert sched(0) == pytest.approx(at_0)
    assert sched(30) == pytest.approx(at_30)


def test_each_member_has_its_schedules_lambda_at_every_epoch():
    # a member's λ is its own schedule's at the epoch: a part of the module, not of a callback
    cold = {"_target_": "pgnn.modules.lambda_rules.Cold", "value": 50.0, "off_epochs": 10, "ramp_epochs": 10}
    warm = {"_target_": "pgnn.modules.lambda_rules.Warm", "start": 500, "floor": 50, "gamma": 0.9}
    members = [
        MemberSpec(use_penalty=True, lambda_schedule=cold),
        MemberSpec(use_penalty=False),
        MemberSpec(use_penalty=True, lambda_schedule=warm),
    ]
    group = MemberGroup(net={"_target_": "pgnn.modules.networks.MLP"}, members=members)
    # cold: off until epoch 10, then (e - 10 + 1)/10 of 50; an FFNN member 0; warm: max(50, 500 * 0.9^e)
    assert group.lambdas_at(4) == [0.0, 0.0, pytest.approx(328.05)]
    assert group.lambdas_at(14) == [pytest.approx(25.0), 0.0, pytest.approx(114.39, abs=0.01)]
    group.on_train_epoch_start()  # no trainer: epoch 0
    assert group.lambdas() == [0.0, 0.0, pytest.approx(500.0)]
