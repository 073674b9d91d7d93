"""Both DVC pipelines are complete: every stage of dvc.yaml (the quick pipeline) and of
shipped/dvc.yaml (the shipped artifacts), `foreach` and `matrix` stages expanded by DVC itself,
runs a command that parses with the real CLI (or a project script), its `deps` cover every project
module that command imports (so DVC re-runs it when that code changes) and no other (so a change to
the planners does not retrain a model), and its `params` name keys that exist in the params file."""

from __future__ import annotations

import ast
import re
import shlex
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import pytest
import yaml

from _helpers import lookup

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "pipeline"
DVC_FILES = ("dvc.yaml", "shipped/dvc.yaml")  # the quick pipeline, the shipped artifacts


@dataclass(frozen=True)
class StageDef:
    """One expanded stage as DVC reads it: paths absolute (each stage's `wdir` applied)."""

    file: str                          # the dvc.yaml it comes from, relative to the repository root
    name: str                          # as DVC names it: train@one-hot, train_ship@numeric
    cmd: str
    wdir: Path
    deps: tuple[Path, ...]             # file and folder deps (not params)
    params: tuple[tuple[Path, str], ...]  # (params file, dotted key) per listed key
    outs: tuple[Path, ...]             # outs, metrics and plots
    frozen: bool = False               # `frozen: true`: never run by `dvc repro`, deps never checked

    @property
    def label(self) -> str:
        return f"{self.file}:{self.name}"


def dvc_stages(dvc_file: str) -> dict[str, StageDef]:
    """The stages of one dvc.yaml through DVC's own loader (vars, `foreach` and `matrix` expanded,
    `${item}` substituted, `wdir` resolved)."""
    from dvc.dvcfile import load_file
    from dvc.repo import Repo

    repo = Repo(str(ROOT))
    try:
        out = {}
        for name, st in load_file(repo, dvc_file).stages.items():
            params = tuple((Path(d.fs_path), key) for d in st.deps if hasattr(d, "params") for key in d.params)
            deps = tuple(Path(d.fs_path) for d in st.deps if not hasattr(d, "params"))
            out[name] = StageDef(dvc_file, name, st.cmd, Path(st.wdir), deps, params,
                                 tuple(Path(o.fs_path) for o in st.outs), bool(st.frozen))
        return out
    finally:
        repo.close()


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


def command_modules(stage: StageDef) -> set[str]:
    """The project modules the stage's command starts from: for `supernominal ...`, the handler the
    real argument parser picks (module, function); for `python SCRIPT.py ...`, the script's imports."""
    argv = shlex.split(stage.cmd)
    if argv[0] == "python":
        script = stage.wdir / argv[1]
        assert script.suffix == ".py" and script.is_file(), f"{stage.label}: {argv[1]!r} is not a script"
        return set().union(*(_imported(ast.walk(_parse(f)), "__main__", False) for f in script_files(script)))
    assert argv[0] == "supernominal", f"{stage.label} ({stage.cmd!r}): neither supernominal nor a python script"
    try:
        args = _parser().parse_args(argv[1:])
    except SystemExit:
        pytest.fail(f"{stage.label} ({stage.cmd!r}): the supernominal CLI rejects these arguments")
    return handler_imports(args.func.__module__, args.func.__name__)


def script_files(script: Path) -> set[Path]:
    """A script and the modules beside it that it imports (`from _report import provenance`), transitively."""
    seen, todo = set(), [script.resolve()]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        for node in ast.walk(_parse(f)):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            todo.extend(f.parent / f"{n}.py" for n in names if (f.parent / f"{n}.py").is_file())
    return seen


def command_files(stage: StageDef) -> set[Path]:
    """Files the command runs besides project modules: a `python SCRIPT.py` stage's script and the
    modules beside it that it imports."""
    argv = shlex.split(stage.cmd)
    return script_files(stage.wdir / argv[1]) if argv[0] == "python" else set()


def is_code(path: Path) -> bool:
    """False for a file with nothing but a docstring (an empty package __init__)."""
    body = _parse(path).body
    return not all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


def stage_modules(stage: StageDef) -> set[Path]:
    names = module_closure(command_modules(stage))
    return {f for f in map(module_file, names) if is_code(f)} | command_files(stage)


def covered(files: set[Path], deps) -> set[Path]:
    """The files among `files` that a dep (a file, or a folder above them) covers."""
    dep_paths = [Path(d).resolve() for d in deps]
    return {f for f in files if any(f == d or d in f.parents for d in dep_paths)}


def uncovered(files: set[Path], deps) -> list[str]:
    return sorted(str(f.relative_to(ROOT)) for f in files - covered(files, deps))


STAGES, SHIPPED = (dvc_stages(f) for f in DVC_FILES)
ALL_STAGES = {s.label: s for s in (*STAGES.values(), *SHIPPED.values())}


def test_both_files_are_read_with_their_expansions():
    """DVC expands `matrix` (dvc.yaml's train) and `foreach` over `vars` (shipped/dvc.yaml's
    train_ship), and resolves shipped/dvc.yaml's `wdir: ..` to the repository root."""
    encodings = {"numeric", "one-hot", "less-than", "supported-range"}
    assert {f"train@{e}" for e in encodings} <= set(STAGES)
    assert {f"train_ship@{e}" for e in encodings} | {f"train_ship_x0@{e}" for e in encodings} <= set(SHIPPED)
    assert "${" not in " ".join(s.cmd for s in ALL_STAGES.values())
    assert {s.wdir.resolve() for s in SHIPPED.values()} == {ROOT}
    assert ROOT / "models/one-hot.pt" in SHIPPED["train_ship@one-hot"].outs


def test_only_data_and_training_stages_are_frozen():
    """A frozen stage is never rerun and its deps are never checked (docs/pipeline.md, "Frozen
    stages"). Only the stages that make the shipped models and their data may be frozen, so that every
    evaluation and benchmark a report comes from stays what `dvc repro` makes; the quick pipeline
    freezes nothing."""
    making = (["supernominal", "datagen"], ["supernominal", "train"], ["supernominal", "retime"])
    frozen = [s for s in ALL_STAGES.values() if s.frozen]
    assert {s.file for s in frozen} == {"shipped/dvc.yaml"}
    assert [s.label for s in frozen if s.cmd.split()[:2] not in making] == []
    assert SHIPPED["train_ship@one-hot"].frozen and not SHIPPED["evaluate_mbm"].frozen


@pytest.mark.parametrize("label", sorted(ALL_STAGES))
def test_stage_deps_cover_the_code_its_command_imports(label):
    stage = ALL_STAGES[label]
    files = stage_modules(stage)
    assert any(f.name != "cli.py" for f in files), files  # the walk found the stage's own modules
    missing = uncovered(files, stage.deps)
    assert not missing, f"stage {label!r} ({stage.cmd}) imports {missing}, not covered by its deps"


ENTRY_POINT = ROOT / "pipeline/cli.py"  # `supernominal` itself: every such command runs it


def overcovered(stage: StageDef) -> list[str]:
    """Project code files (the package's and the benchmark scripts') that the stage's deps cover but its
    command never imports (the entry point of a `supernominal` command aside): a change there would
    re-run the stage for nothing."""
    code = {f for folder in (PACKAGE, "benchmarks") for f in (ROOT / folder).rglob("*.py") if is_code(f)}
    allowed = stage_modules(stage) | ({ENTRY_POINT} if shlex.split(stage.cmd)[0] == "supernominal" else set())
    return sorted(str(f.relative_to(ROOT)) for f in covered(code, stage.deps) - allowed)


@pytest.mark.parametrize("label", sorted(ALL_STAGES))
def test_stage_deps_cover_no_code_its_command_does_not_import(label):
    stage = ALL_STAGES[label]
    extra = overcovered(stage)
    assert not extra, f"stage {label!r} ({stage.cmd}) depends on {extra}, which it never imports"


def test_a_training_stage_is_not_rerun_by_a_change_to_inference_code():
    """The sampler, the refinement, the planners and the validator are not training code: a change
    there re-runs the evaluations, not the training of the shipped models (an hour on this machine)."""
    inference = {"pipeline/diffusion/sampling.py", "pipeline/refine/refine.py", "pipeline/planners/base.py",
                 "pipeline/core/validity.py", "pipeline/core/execution.py"}
    for label in ("shipped/dvc.yaml:train_ship@one-hot", "shipped/dvc.yaml:train_scene", "dvc.yaml:train@numeric"):
        stage = ALL_STAGES[label]
        assert uncovered({ROOT / f for f in inference}, stage.deps) == sorted(inference), label
    evaluation = ALL_STAGES["shipped/dvc.yaml:evaluate_full"]
    assert not uncovered({ROOT / f for f in inference}, evaluation.deps)


def test_an_extra_dep_is_reported():
    stage = ALL_STAGES["shipped/dvc.yaml:train_scene"]
    widened = StageDef(stage.file, stage.name, stage.cmd, stage.wdir, (*stage.deps, ROOT / "pipeline/refine"),
                       stage.params, stage.outs)
    assert "pipeline/refine/time_optimal.py" in overcovered(widened)
    assert not overcovered(stage)


def test_the_walk_follows_lazy_imports_into_the_planners():
    """The evaluate stage reaches the planners, OMPL planning and the diffusion model only through
    imports inside functions: the walk must see them."""
    files = {str(f.relative_to(ROOT)) for f in stage_modules(STAGES["evaluate"])}
    assert {"pipeline/plan.py", "pipeline/diffusion/model.py", "pipeline/task_sampler.py"} <= files, files
    assert not any(f.startswith("pipeline/data/") and f.endswith("generate.py") for f in files)


def test_a_script_stage_needs_its_script_and_what_it_imports():
    stage = SHIPPED["tracking"]
    files = {str(f.relative_to(ROOT)) for f in stage_modules(stage)}
    assert {"benchmarks/tracking.py", "pipeline/simulate.py"} <= files, files
    assert "benchmarks/tracking.py" in uncovered(stage_modules(stage), [d for d in stage.deps
                                                                        if d.name != "tracking.py"])


def test_a_missing_dep_is_reported():
    stage = STAGES["plan"]
    deps = [d for d in stage.deps if d != ROOT / "pipeline/data/stages.py"]
    assert "pipeline/data/stages.py" in uncovered(stage_modules(stage), deps)


@pytest.mark.parametrize("label", sorted(ALL_STAGES))
def test_stage_params_exist_in_params_yaml(label):
    stage = ALL_STAGES[label]
    for path, key in stage.params:
        assert path.is_file(), f"stage {label!r}: params file {path} does not exist"
        try:
            lookup(yaml.safe_load(path.read_text()), key)
        except KeyError:
            pytest.fail(f"stage {label!r} lists params {key!r}, which {path.relative_to(ROOT)} lacks")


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
    listed = {k.removeprefix("data.") for _, k in STAGES["label"].params}
    assert {"workers", "executor", "ray_address"}.isdisjoint(changed)
    assert listed == changed, (sorted(listed - changed), sorted(changed - listed))


def test_stage_commands_name_their_folders():
    """The data stages' folders are arguments of their commands: every data dep and every out
    (metrics and plots included) is one of them or lies inside one."""
    for name in ("tasks", "plan", "time", "label"):
        stage = STAGES[name]
        args = shlex.split(stage.cmd)
        assert "--params" in args, stage.cmd
        folders = {(stage.wdir / a).resolve() for a in args[2:] if re.fullmatch(r"[\w./-]+", a) and "/" in a}
        data_deps = {d for d in stage.deps if ROOT / PACKAGE not in d.parents}
        unnamed = {p for p in data_deps | set(stage.outs) if not any(p == f or f in p.parents for f in folders)}
        assert not unnamed, (name, sorted(map(str, unnamed)))


def test_no_shipped_stage_depends_on_a_folder_the_quick_pipeline_writes_into():
    """`make repro` must leave the shipped reports up to date: no dep of shipped/dvc.yaml is a folder
    that holds an output of the quick pipeline (the models/ folder holds models/repro/, for one)."""
    quick_outs = [o for s in STAGES.values() for o in s.outs]
    for stage in SHIPPED.values():
        for dep in stage.deps:
            inside = [o for o in quick_outs if dep in o.parents]
            assert not inside, f"{stage.label} depends on {dep}, which holds the quick pipeline's {inside}"
