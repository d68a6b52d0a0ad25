"""Adam's settings are refused exactly where ``torch.optim.Adam`` refuses them, and the λ schedule's errors name
the key the user set (``lambda_imp``, which ``conf/lambda_schedule/*.yaml`` interpolate, or ``lambda_schedule.<key>``).
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import torch
from helpers.configs import compose_train
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S

from pgnn.errors import ConfigError
from pgnn.training.checks import adam_settings, build_schedule

# (overrides of model.optimizer, the same as torch.optim.Adam keywords, the key the message must name)
BAD_ADAM = [
    (["model.optimizer.lr=-0.001"], {"lr": -0.001}, "model.optimizer.lr = -0.001"),
    (["model.optimizer.lr=nan"], {"lr": math.nan}, "model.optimizer.lr = nan"),
    (["+model.optimizer.eps=-1e-8"], {"eps": -1e-8}, "model.optimizer.eps = -1e-08"),
    (["+model.optimizer.betas=[-0.1,0.999]"], {"betas": (-0.1, 0.999)}, "model.optimizer.betas = [-0.1, 0.999]"),
    (["+model.optimizer.betas=[1.0,0.999]"], {"betas": (1.0, 0.999)}, "model.optimizer.betas = [1.0, 0.999]"),
    (["+model.optimizer.betas=[0.9,1.0]"], {"betas": (0.9, 1.0)}, "model.optimizer.betas = [0.9, 1.0]"),
    (["+model.optimizer.betas=[0,0.999]"], {"betas": (0, 0.999)}, "model.optimizer.betas = [0, 0.999]"),  # int 0
    (["+model.optimizer.weight_decay=-0.01"], {"weight_decay": -0.01}, "model.optimizer.weight_decay = -0.01"),
    (
        ["+model.optimizer.foreach=true", "+model.optimizer.fused=true"],
        {"foreach": True, "fused": True},
        "model.optimizer.foreach = True with model.optimizer.fused = True",
    ),
    (
        ["model.optimizer.lr={_target_:torch.tensor,data:0.01}", "+model.optimizer.foreach=true"],
        {"lr": torch.tensor(0.01), "foreach": True},
        "model.optimizer.lr = ",
    ),
]
GOOD_ADAM = [
    (["model.optimizer.lr=0"], {"lr": 0}),
    (["model.optimizer.lr=0.01", "+model.optimizer.eps=0.0"], {"lr": 0.01, "eps": 0.0}),
    (["+model.optimizer.betas=[0.0,0.0]"], {"betas": (0.0, 0.0)}),
    (["+model.optimizer.betas=[0.5,0.9999]"], {"betas": (0.5, 0.9999)}),
    (["+model.optimizer.fused=true", "+model.optimizer.capturable=true"], {"fused": True, "capturable": True}),
    (["model.optimizer.lr={_target_:torch.tensor,data:0.01}"], {"lr": torch.tensor(0.01)}),
]


def _torch_adam(**kwargs) -> torch.optim.Adam:
    return torch.optim.Adam([torch.zeros(2, requires_grad=True)], **kwargs)


@pytest.mark.parametrize(("overrides", "kwargs", "named"), BAD_ADAM, ids=[" ".join(c[0]) for c in BAD_ADAM])
def test_adam_refuses_what_torch_refuses(overrides, kwargs, named):
    with pytest.raises((ValueError, RuntimeError)):  # torch's own verdict; RuntimeError: fused with foreach
        _torch_adam(**kwargs)
    with pytest.raises(ConfigError) as err:
        adam_settings(compose_train(*overrides))
    assert str(err.value).startswith(named), str(err.value)
    assert " invalid: torch.optim.Adam refuses " in str(err.value)


@pytest.mark.parametrize(("overrides", "kwargs"), GOOD_ADAM, ids=[" ".join(c[0]) for c in GOOD_ADAM])
def test_adam_accepts_what_torch_accepts(overrides, kwargs):
    torch_group = _torch_adam(**kwargs).param_groups[0]
    settings = adam_settings(compose_train(*overrides))
    assert settings.lr == pytest.approx(float(torch_group["lr"]))
    assert settings.betas == pytest.approx(tuple(float(b) for b in torch_group["betas"]))
    assert settings.eps == torch_group["eps"]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["lambda_imp=-5"], "lambda_imp = -5 is invalid: must be a finite number >= 0"),
        (["lambda_schedule.value=-5"], "lambda_schedule.value = -5 is invalid: must be a finite number >= 0"),
        (["lambda_imp=nan"], "lambda_imp = nan is invalid"),
        (["lambda_imp=fifty"], "lambda_imp = 'fifty' is invalid: must be a number"),
        (["lambda_schedule=cold", "lambda_imp=-5"], "lambda_imp = -5 is invalid"),
        (["lambda_schedule=cold", "lambda_schedule.off_epochs=-1"], "lambda_schedule.off_epochs = -1 is invalid"),
        (["lambda_schedule=warm", "lambda_imp=-5"], "lambda_imp = -5 is invalid"),  # warm: floor: ${lambda_imp}
        (["lambda_schedule=warm", "lambda_imp=600"], "lambda_imp = 600 is invalid: must be <= lambda_schedule.start"),
        (["lambda_schedule=warm", "lambda_schedule.floor=600"], "lambda_schedule.floor = 600 is invalid"),
        (["lambda_schedule=warm", "lambda_schedule.start=-1"], "lambda_schedule.start = -1 is invalid"),
        (["lambda_schedule=annealing", "lambda_imp=-5"], "lambda_imp = -5 is invalid"),
        (["lambda_schedule=annealing", "lambda_schedule.alpha=0"], "lambda_schedule.alpha = 0 is invalid"),
        (["lambda_schedule=relobralo", "lambda_imp=-5"], "lambda_imp = -5 is invalid"),
        (["+lambda_schedule.gain=2"], "lambda_schedule cannot be built: "),
    ],
)
def test_schedule_errors_name_the_key_the_user_set(overrides, message):
    with pytest.raises(ConfigError) as err:
        build_schedule(compose_train(*overrides))
    assert str(err.value).startswith(message), str(err.value)
    assert "\n" not in str(err.value)


def test_cli_refuses_before_anything_is_written(tmp_path):
    """``python -m pgnn.train`` exits 2 with one line naming the key typed; nothing is left (both at once)."""
    cases = {
        "model.optimizer.lr=-0.001": "error: model.optimizer.lr = -0.001 is invalid: torch.optim.Adam refuses it",
        "lambda_imp=-5": "error: lambda_imp = -5 is invalid: must be a finite number >= 0",
    }
    procs = {}
    for i, override in enumerate(cases):
        out = tmp_path / f"outputs{i}"
        command = [sys.executable, "-m", "pgnn.train", override, f"paths.output_dir={out}", f"paths.data_dir={out}/d"]
        procs[override] = (out, subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    for override, (out, proc) in procs.items():
        _, stderr = proc.communicate(timeout=HANG_GUARD_S)
        stderr = stderr.decode()
        assert proc.returncode == 2, stderr
        assert len(stderr.splitlines()) == 1 and stderr.startswith(cases[override]), stderr
        assert "lambda_schedule" not in stderr
        assert not out.exists() or not list(out.rglob("*")), [str(p) for p in out.rglob("*")]
