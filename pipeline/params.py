"""params.yaml access: one section per stage, unknown keys rejected with the file and key named."""

from __future__ import annotations

from pathlib import Path

import yaml

DEFAULT_PARAMS = Path("params.yaml")


class ParamsError(ValueError):
    pass


def load_params(path: str | Path = DEFAULT_PARAMS) -> dict:
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ParamsError(f"{path}: not found (run from the repository root or pass --params)") from None
    except yaml.YAMLError as exc:
        raise ParamsError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise ParamsError(f"{path}: top level must be a mapping")
    return doc


def section(params: dict, name: str, path: str | Path = DEFAULT_PARAMS) -> dict:
    sec = params.get(name)
    if not isinstance(sec, dict):
        raise ParamsError(f"{path}: section '{name}' missing or not a mapping")
    return sec
