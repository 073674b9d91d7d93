"""params.yaml parses into the stage configs, the data defaults in the package are params.yaml's,
and the paper profile (profiles/paper.sh: `dvc exp run -S` overrides) sets only keys that exist."""

import shlex
import shutil
from pathlib import Path

import pytest
import yaml

from pipeline.data.stages import DataParams
from pipeline.evaluate import EvalParams
from pipeline.train import TrainConfig

from _helpers import lookup

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "profiles" / "paper.sh"


def _params() -> dict:
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def test_params_yaml_parses():
    p = _params()
    DataParams.from_dict(p["data"])
    for section in ("train", "train_ship", "train_ship_x0"):
        TrainConfig.from_dict(p[section])
    assert TrainConfig.from_dict(p["train_ship_scene"]).obstacle_cond
    for section in ("evaluate", "evaluate_full", "evaluate_500"):
        EvalParams.from_dict(p[section])


def test_the_packaged_data_defaults_are_params_yaml():
    """`supernominal datagen` / `stage` without --params use DataParams' defaults: they must be the
    repository's params.yaml `data` section, key for key."""
    assert DataParams.from_dict(_params()["data"]) == DataParams()
    assert set(_params()["data"]) == set(DataParams.__dataclass_fields__)


def paper_overrides() -> list[str]:
    """The `-S key=value` arguments of profiles/paper.sh, as the shell passes them to dvc."""
    words = shlex.split(PAPER.read_text().replace("\\\n", " "), comments=True)
    return [words[i + 1] for i, w in enumerate(words) if w in ("-S", "--set-param")]


def test_every_key_the_paper_profile_sets_exists_in_params_yaml():
    overrides = paper_overrides()
    assert overrides, f"{PAPER}: no -S overrides found"
    params = _params()
    for override in overrides:
        key, sep, _ = override.partition("=")
        assert sep and not key.startswith(("+", "~")), f"{override!r}: the profile only changes existing keys"
        try:
            lookup(params, key)
        except KeyError:
            pytest.fail(f"profiles/paper.sh sets {key!r}, which params.yaml lacks")


@pytest.fixture
def paper_params(tmp_path) -> dict:
    """params.yaml with the paper overrides applied by DVC's own `--set-param` code."""
    from dvc.utils.hydra import apply_overrides

    path = tmp_path / "params.yaml"
    shutil.copy(ROOT / "params.yaml", path)
    apply_overrides(path, paper_overrides())
    return yaml.safe_load(path.read_text())


def test_paper_profile_is_paper_scale_and_trains_the_shipped_models(paper_params):
    default = _params()
    data = DataParams.from_dict(paper_params["data"])
    assert DataParams.from_dict(default["data"]).n_tasks <= 2000 < 25000 <= data.n_tasks
    paper_eval = EvalParams.from_dict(paper_params["evaluate"])
    assert paper_eval.n_tasks == 500
    assert paper_eval.methods == EvalParams.from_dict(default["evaluate_500"]).methods  # the paper's benchmark: every method
    assert TrainConfig.from_dict(paper_params["train"]) == TrainConfig.from_dict(default["train_ship"])
    changed = {k for k in default if paper_params[k] != default[k]}
    assert changed == {"data", "train", "evaluate"}  # the DVC stages' sections, nothing else
