"""params.yaml and the paper profile parse into the stage configs, and differ where they should."""

from pathlib import Path

import pytest
import yaml

from pipeline.datagen import DataParams
from pipeline.evaluate import EvalParams
from pipeline.train import TrainConfig

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("path", ["params.yaml", "profiles/paper.yaml"])
def test_profiles_parse(path):
    p = yaml.safe_load((ROOT / path).read_text())
    DataParams.from_dict(p["data"])
    TrainConfig.from_dict(p["train"])
    TrainConfig.from_dict(p["train_ship"])
    for section in ("evaluate", "evaluate_full"):
        EvalParams.from_dict(p[section])
    if path == "params.yaml":  # the extra sections of the default file
        EvalParams.from_dict(p["evaluate_500"])
        assert TrainConfig.from_dict(p["train_ship_scene"]).obstacle_cond


def test_paper_profile_is_paper_scale():
    default = yaml.safe_load((ROOT / "params.yaml").read_text())
    paper = yaml.safe_load((ROOT / "profiles/paper.yaml").read_text())
    assert default["data"]["n_tasks"] <= 2000 < 25000 <= paper["data"]["n_tasks"]
    assert paper["evaluate"]["n_tasks"] == 500
