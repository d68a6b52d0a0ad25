"""Training protocols (conf/protocol): what each sets, and that experiments still override them."""

import numpy as np
import pytest
from helpers.configs import compose_train
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf


def test_paper_is_the_default_and_is_todays_protocol():
    cfg = compose_train()
    assert cfg.protocol.name == "paper"
    assert OmegaConf.to_container(compose_train("protocol=paper")) == OmegaConf.to_container(cfg)
    stopping = cfg.callbacks.early_stopping
    assert (stopping.monitor, stopping.mode, stopping.patience, stopping.min_delta) == ("val/mse", "min", 20, 0.0)
    assert cfg.trainer.max_epochs == 1000
    assert cfg.callbacks.model_checkpoint.monitor == "val/mse"  # the best-validation checkpoint is tested


def test_budget_trains_a_fixed_number_of_epochs_and_tests_the_best_checkpoint():
    cfg = compose_train("protocol=budget")
    assert cfg.protocol.name == "budget" and cfg.callbacks.early_stopping is None
    assert cfg.trainer.max_epochs == 200
    assert (cfg.callbacks.model_checkpoint.monitor, cfg.callbacks.model_checkpoint.mode) == ("val/mse", "min")
    paper = compose_train()
    budget, paper = OmegaConf.to_container(cfg), OmegaConf.to_container(paper)
    for plain in (budget, paper):  # nothing else changes
        del plain["protocol"], plain["trainer"]["max_epochs"], plain["callbacks"]["early_stopping"]
    assert budget == paper
    assert compose_train("protocol=budget", "trainer.max_epochs=300").trainer.max_epochs == 300  # the command line wins


@pytest.mark.parametrize(
    "experiment",
    ["table1", "table2", "lambda_ablation", "evaluation", "conditions", "models", "data_efficiency", "folds"],
)
@pytest.mark.parametrize("protocol", ["paper", "budget"])
def test_every_experiment_composes_with_both_protocols(experiment, protocol):
    cfg = compose_train(f"experiment={experiment}", f"protocol={protocol}", hydra=True)
    assert cfg.protocol.name == protocol and (cfg.callbacks.early_stopping is None) == (protocol == "budget")


@pytest.fixture
def probe_experiment():
    """An experiment that overrides the protocol, in Hydra's ConfigStore for this test only: left there, it
    would be one of the options that the completion tests (tests/test_console_scripts.py) expect from conf/."""
    store = ConfigStore.instance()
    store.store(
        group="experiment",
        name="_protocol_override_probe",
        package="_global_",
        node={"defaults": [{"override /protocol": "budget"}], "trainer": {"max_epochs": 7}},
    )
    yield "_protocol_override_probe"
    del store.repo["experiment"]["_protocol_override_probe.yaml"]


def test_an_experiment_applied_last_overrides_the_protocol(probe_experiment):
    cfg = compose_train(f"experiment={probe_experiment}")
    assert cfg.protocol.name == "budget" and cfg.callbacks.early_stopping is None and cfg.trainer.max_epochs == 7


def test_evaluation_sweeps_protocols_and_folds_into_distinct_job_directories():
    cfg = compose_train("experiment=evaluation", hydra=True)
    params = cfg.hydra.sweeper.params
    assert params.protocol == "paper,budget" and params["data.split_seed"] == "0,1,2,3,4"
    subdir = cfg.hydra.sweep.subdir
    for key in ("scenario", "model", "protocol", "split_seed", "seed"):
        assert f"{key}=" in subdir


@pytest.mark.parametrize(
    ("experiment", "jobs", "swept"),
    [
        ("conditions", 400, ("regime", "scenario", "model", "seed")),
        ("models", 40, ("regime", "scenario", "model", "second_order", "lambda_schedule", "seed")),
        ("data_efficiency", 240, ("regime", "scenario", "train_trajectories", "model", "seed")),
        ("folds", 32, ("regime", "scenario", "model", "split_seed", "seed")),
        ("conditions_baselines", 60, ("regime", "scenario", "model")),
    ],
)
def test_the_study_sweeps_resume_in_one_directory_per_protocol(experiment, jobs, swept):
    for protocol in ("paper", "budget"):
        cfg = compose_train(f"experiment={experiment}", f"protocol={protocol}", hydra=True)
        count = 1
        for value in cfg.hydra.sweeper.params.values():
            count *= len(str(value).split(","))
        assert count == jobs
        # no time or process id in the path: the same command finds its finished jobs again
        trained = experiment != "conditions_baselines"  # a baseline trains nothing: no protocol in its name
        assert cfg.hydra.sweep.dir == f"outputs/study/{experiment}" + (f"_{protocol}" if trained else "")
        assert all(f"{key}=" in cfg.hydra.sweep.subdir for key in swept)
        assert cfg.seed == 0 and cfg.lambda_schedule.name == "constant"


SECOND_EDITION = {  # part -> (jobs, what it sweeps besides regime, excitation, scenario, model)
    "second_edition": (800, ("seed",)),
    "second_edition_prior": (6000, ("model.prior.error", "seed")),
    "second_edition_baselines": (80, ()),
    "second_edition_data_efficiency": (640, ("data.train_trajectories", "seed")),
}


@pytest.mark.parametrize("part", list(SECOND_EDITION))
def test_the_second_editions_parts_share_one_sweep_dir_with_a_directory_per_job(part):
    jobs, swept = SECOND_EDITION[part]
    cfg = compose_train(f"experiment={part}", hydra=True)
    params = cfg.hydra.sweeper.params
    assert set(params) == {"regime", "excitation", "scenario", "model", "seed", *swept}
    assert np.prod([len(str(v).split(",")) for v in params.values()]) == jobs
    assert cfg.hydra.sweep.dir == "outputs/study/second_edition_paper"
    # one job of the part's grid, composed as the launcher does: its directory names every swept value
    job = {k: str(v).split(",")[-1] for k, v in params.items()}
    cfg = compose_train(f"experiment={part}", *(f"{k}={v}" for k, v in job.items()), hydra=True)
    subdir = cfg.hydra.sweep.subdir
    for key, value in job.items():
        name = {"model.prior.error": "prior_error", "data.train_trajectories": "train_trajectories"}.get(key, key)
        assert f"{name}={value}" in subdir.split(","), (key, subdir)
    on_prior = ("residual", "residual_pgnn", "contact_force", "contact_force_pgnn")
    assert ("prior_error=none" in subdir) == (job["model"] not in on_prior)
