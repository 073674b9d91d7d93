"""dvc.yaml is complete: every stage's command parses with the real CLI, its `deps` cover every
project module that command imports (so DVC re-runs it when that code changes), and its `params`
name keys that exist in params.yaml."""

from __future__ import annotations

import ast
import itertools
import re
import shlex
from functools import lru_cache
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "pipeline"


def dvc_stages(path: Path = ROOT / "dvc.yaml") -> dict[str, dict]:
    """The stages of a dvc.yaml, a `matrix` stage expanded into one stage per combination."""
    doc = yaml.safe_load(path.read_text())
    out = {}
    for name, stage in doc["stages"].items():
        matrix = stage.get("matrix")
        if not matrix:
            out[name] = stage
            continue
        keys = list(matrix)
        for combo in itertools.product(*(matrix[k] for k in keys)):
            text = yaml.safe_dump({k: v for k, v in stage.items() if k != "matrix"})
            for k, v in zip(keys, combo):
                text = text.replace("${item.%s}" % k, str(v))
            out[f"{name}@{'-'.join(map(str, combo))}"] = yaml.safe_load(text)
    return out


# ---------------------------------------------------------------- the modules a command imports

def module_file(name: str) -> Path | None:
    """The file of project module `name` (pipeline.x.y), None for modules outside the project."""
    if name != PACKAGE and not name.startswith(PACKAGE + "."):
        return None
    base = ROOT.joinpath(*name.split("."))
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _parents(name: str) -> list[str]:
    """pipeline.a.b -> [pipeline, pipeline.a]: importing a module runs its packages' __init__ first."""
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _imported(nodes, current: str, is_package: bool) -> set[str]:
    """Modules named by the import statements among `nodes` (of module `current`), with a
    `from X import name` counted as X.name too when that is a module of its own."""
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = current.split(".") if is_package else current.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names if module_file(f"{mod}.{a.name}"))
    return {m for m in found if module_file(m)}


@lru_cache(maxsize=None)
def _parse(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def module_closure(start: set[str]) -> set[str]:
    """Every project module imported, at the top or inside a function, by `start`, transitively."""
    seen, todo = set(), list(start)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = module_file(name)
        todo.extend(_parents(name))
        todo.extend(_imported(ast.walk(_parse(path)), name, path.name == "__init__.py"))
    return seen


def handler_imports(module: str, function: str) -> set[str]:
    """What running `function` of `module` imports: the module's top-level imports and those of the
    module-level functions and classes reachable from `function` by name, not the whole module
    (pipeline/cli.py holds every command's handler)."""
    tree = _parse(module_file(module))
    defs = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    top = [n for n in tree.body if not isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    nodes = [x for n in top for x in ast.walk(n)]
    reach, todo = set(), [function]
    while todo:
        name = todo.pop()
        if name in reach or name not in defs:
            continue
        reach.add(name)
        body = list(ast.walk(defs[name]))
        nodes += body
        todo.extend(n.id for n in body if isinstance(n, ast.Name))
    return _imported(nodes, module, False) | {module}


@lru_cache(maxsize=None)
def _parser():
    from pipeline.cli import build_parser

    return build_parser()


def command_handler(cmd: str) -> tuple[str, str]:
    """(module, function) that `supernominal ...` runs for `cmd`, from the real argument parser."""
    argv = shlex.split(cmd)
    assert argv[0] == "supernominal", f"{cmd!r}: not a supernominal command"
    try:
        args = _parser().parse_args(argv[1:])
    except SystemExit:
        pytest.fail(f"{cmd!r}: the supernominal CLI rejects these arguments")
    return args.func.__module__, args.func.__name__


def is_code(path: Path) -> bool:
    """False for a file with nothing but a docstring (an empty package __init__)."""
    body = _parse(path).body
    return not all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


def stage_modules(stage: dict) -> set[Path]:
    module, function = command_handler(stage["cmd"])
    names = module_closure(handler_imports(module, function))
    return {f for f in map(module_file, names) if is_code(f)}


def uncovered(files: set[Path], deps: list[str]) -> list[str]:
    dep_paths = [(ROOT / d).resolve() for d in deps]
    return sorted(str(f.relative_to(ROOT)) for f in files
                  if not any(f == d or d in f.parents for d in dep_paths))


STAGES = dvc_stages()


@pytest.mark.parametrize("name", sorted(STAGES))
def test_stage_deps_cover_the_code_its_command_imports(name):
    stage = STAGES[name]
    files = stage_modules(stage)
    assert any(f.name != "cli.py" for f in files), files  # the walk found the stage's own modules
    missing = uncovered(files, stage.get("deps", []))
    assert not missing, f"dvc.yaml stage {name!r} ({stage['cmd']}) imports {missing}, not covered by its deps"


def test_the_walk_follows_lazy_imports_into_the_planners():
    """The evaluate stage reaches the planners, OMPL planning and the diffusion model only through
    imports inside functions: the walk must see them."""
    files = {str(f.relative_to(ROOT)) for f in stage_modules(STAGES["evaluate"])}
    assert {"pipeline/plan.py", "pipeline/diffusion/model.py", "pipeline/task_sampler.py"} <= files, files
    assert not any(f.startswith("pipeline/data/") and f.endswith("generate.py") for f in files)


def test_a_missing_dep_is_reported():
    stage = dict(STAGES["plan"], deps=[d for d in STAGES["plan"]["deps"] if d != "pipeline/data"])
    assert "pipeline/data/stages.py" in uncovered(stage_modules(stage), stage["deps"])


def _lookup(doc: dict, dotted: str):
    node = doc
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(dotted)
        node = node[part]
    return node


@pytest.mark.parametrize("name", sorted(STAGES))
def test_stage_params_exist_in_params_yaml(name):
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for entry in STAGES[name].get("params", []):
        keys = [entry] if isinstance(entry, str) else [k for f, ks in entry.items() for k in ks]
        for key in keys:
            try:
                _lookup(params, key)
            except KeyError:
                pytest.fail(f"dvc.yaml stage {name!r} lists params {key!r}, which params.yaml lacks")


def test_the_label_stage_tracks_every_parameter_its_shards_record():
    """The label stage's params are exactly the data keys whose change changes the dataset's shard
    records (DataParams.shard_job over all shards): not workers, executor or ray_address, whose
    change must not re-run it."""
    from dataclasses import fields, replace

    from pipeline.data.stages import DataParams

    base = DataParams(n_tasks=10, shard_size=4, families="tabletop:1")

    def pair(name: str) -> tuple[DataParams, DataParams]:
        """`base` and `base` with `name` changed (executor and address as a pair that checks)."""
        if name == "executor":
            return base, replace(base, executor="ray")
        if name == "ray_address":
            on_ray = replace(base, executor="ray")
            return on_ray, replace(on_ray, ray_address="auto")
        value = getattr(base, name)
        if isinstance(value, str):
            return base, replace(base, **{name: value + ",tabletop:1"})
        return base, replace(base, **{name: value * 0.9 if isinstance(value, float) else value + 1})

    changed = set()
    for f in fields(DataParams):
        a, b = pair(f.name)
        b.check()
        if [a.shard_job(s) for s in range(a.n_shards)] != [b.shard_job(s) for s in range(b.n_shards)]:
            changed.add(f.name)
    listed = {k.removeprefix("data.") for k in STAGES["label"]["params"] if isinstance(k, str)}
    assert {"workers", "executor", "ray_address"}.isdisjoint(changed)
    assert listed == changed, (sorted(listed - changed), sorted(changed - listed))


def test_stage_commands_name_their_folders():
    """The data stages' folders are arguments of their commands, as DVC's deps and outs."""
    for name in ("tasks", "plan", "time", "label"):
        stage = STAGES[name]
        args = shlex.split(stage["cmd"])
        assert "--params" in args, stage["cmd"]
        folders = {a for a in args[2:] if re.fullmatch(r"[\w./-]+", a) and "/" in a}
        data_deps = {d for d in stage.get("deps", []) if not d.startswith("pipeline")}
        outs = {o if isinstance(o, str) else next(iter(o)) for o in stage["outs"]}
        assert data_deps | outs <= folders, (name, sorted(data_deps | outs - folders))
