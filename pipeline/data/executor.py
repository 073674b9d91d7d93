"""One executor for the jobs of the data stages and the evaluation: a local process pool or Ray.

`map_jobs(fn, jobs, config)` calls `fn(*job)` for every job, each in a fresh process by default
(OMPL's generator can be seeded once per process, so a process never runs two jobs), and hands the
results to the calling process as they finish. `executor_session(config)` connects to (or starts)
Ray before anything is written and shuts down what it started; the Ray address is checked within
seconds, since ray.init itself retries an unreachable or non-Ray address for minutes.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

EXECUTORS = ("local", "ray")
RAY_LOCAL_OBJECT_STORE_BYTES = 256 * 2**20  # shards are ~1 MB each; the default (30% of RAM) is far more
PACKAGE_DIR = Path(__file__).resolve().parents[1]  # `pipeline`, shipped to the workers of a Ray cluster


class ExecutorError(RuntimeError):
    """The executor cannot run the jobs (Ray missing or unreachable, a job failed on Ray)."""


@dataclass(frozen=True)
class ExecutorConfig:
    """Where and how wide the jobs run; never what they compute."""

    kind: str = "local"  # "local": a pool of spawned processes; "ray": one Ray task per job
    workers: int = 2  # processes of the local pool, or CPUs of a new local Ray; a cluster has its own
    ray_address: str | None = None  # None or "local": start a local Ray; "auto", HOST:PORT, ray://HOST:PORT
    fresh_process: bool = True  # each job in a process of its own; False runs a single local worker's
    # jobs in the calling process (for jobs that seed no process-wide generator)

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ExecutorError(f"executor must be 'local' or 'ray', got {self.kind!r}")
        if not isinstance(self.workers, int) or isinstance(self.workers, bool) or self.workers < 1:
            raise ExecutorError(f"executor workers must be an integer >= 1, got {self.workers!r}")


def split_address(address: str, name: str = "ray address") -> tuple[str, str | None, int | None]:
    """('auto'|'local'|'gcs'|'client', host, port) of a Ray address; ExecutorError naming `name` if malformed."""
    if not isinstance(address, str) or not address.strip():
        raise ExecutorError(f"{name} must be auto, HOST:PORT or ray://HOST:PORT, got {address!r}")
    address = address.strip()
    if address in ("auto", "local"):
        return address, None, None
    kind, rest = ("client", address[len("ray://"):]) if address.startswith("ray://") else ("gcs", address)
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ExecutorError(f"{name} {address!r} is not auto, HOST:PORT or "
                            "ray://HOST:PORT (the head node's GCS port is 6379 by default)")
    return kind, host, int(port)


# ---------------------------------------------------------------- running the jobs

def map_jobs(fn: Callable[..., Any], jobs: list[tuple], config: ExecutorConfig, *,
             on_result: Callable[[Any], Any] | None = None, desc: str = "jobs", unit: str = "job",
             progress: bool = True, postfix: Callable[[Any], dict] | None = None) -> list:
    """fn(*job) for every job with the configured executor; results in the order they finish.

    `fn` must be a module-level function (it is pickled by reference). `on_result` runs in this
    process on each result as it arrives (writing it, say) and what it returns is kept instead of
    the result; `postfix(result)` gives the progress bar's postfix. Call it inside
    `executor_session(config)` for Ray. A failing job stops the run: the pool is terminated, the
    Ray tasks still pending are cancelled."""
    from tqdm import tqdm

    if not jobs:
        return []
    kept = []
    bar = tqdm(total=len(jobs), desc=desc, unit=unit, disable=not progress)
    results = None
    try:
        if config.kind == "ray":
            results = _ray_results(fn, jobs, unit)
        elif config.workers == 1 and not config.fresh_process:
            results = (fn(*job) for job in jobs)
        else:
            results = _pool_results(fn, jobs, config.workers)
        for res in results:
            kept.append(on_result(res) if on_result is not None else res)
            bar.update()
            if postfix is not None:
                bar.set_postfix(postfix(res))
    finally:
        if hasattr(results, "close"):
            results.close()  # stops the pool / cancels the Ray tasks still pending
        bar.close()
    return kept


def _call_star(args):
    fn, rest = args[0], args[1:]
    return fn(*rest)


def _pool_results(fn, jobs, workers: int) -> Iterator:
    """Spawned processes, each retired after one job (maxtasksperchild=1); results as they finish."""
    with mp.get_context("spawn").Pool(min(workers, len(jobs)), maxtasksperchild=1) as pool:
        yield from pool.imap_unordered(_call_star, [(fn, *job) for job in jobs])


def _ray_results(fn, jobs, unit: str) -> Iterator:
    """Each job is one Ray task in a worker process of its own (max_calls=1); results as they finish."""
    import ray

    remote = ray.remote(num_cpus=1, max_calls=1, max_retries=2)(fn)
    pending = [remote.remote(*job) for job in jobs]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                res = ray.get(done[0])
            except ray.exceptions.RayError as exc:
                cause = getattr(exc, "cause", None)
                what = _first_line(cause) if isinstance(cause, BaseException) else _first_line(exc)
                raise ExecutorError(f"a {unit} job failed on Ray: {what}") from None
            yield res
    finally:
        for ref in pending:
            try:
                ray.cancel(ref, force=True)
            except Exception:
                pass


# ---------------------------------------------------------------- Ray session

@contextmanager
def executor_session(config: ExecutorConfig):
    """Connects to (or starts) Ray for the ray executor, before anything is written; shuts down
    what it started. A no-op for the local executor, and for a Ray the caller already started."""
    if config.kind != "ray":
        yield
        return
    try:
        import ray
    except ImportError:
        raise ExecutorError("executor 'ray' needs the ray package: pip install 'ray>=2.30'") from None
    if ray.is_initialized():  # the caller's Ray (a benchmark, a notebook): use it, leave it running
        yield
        return
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_MODE", "RAY_USAGE_STATS_ENABLED")}
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # ray.init sets RAY_AUTH_MODE for a local instance
    try:
        if config.ray_address in (None, "local"):
            kwargs = dict(address="local", num_cpus=config.workers, include_dashboard=False,
                          object_store_memory=RAY_LOCAL_OBJECT_STORE_BYTES)
            where = f"a new local Ray instance ({config.workers} CPUs)"
        else:
            address = check_ray_address(config.ray_address)
            # ship this package to the workers: they run the driver's code, not whatever they have installed
            kwargs = dict(address=address, runtime_env={"py_modules": [str(PACKAGE_DIR)],
                                                        "excludes": ["__pycache__", "*.pyc"]})
            where = f"the Ray cluster at {address}"
        try:
            ray.init(log_to_driver=False, logging_level=logging.WARNING, **kwargs)
        except Exception as exc:  # ConnectionError, RuntimeError (version mismatch), ValueError...
            raise ExecutorError(f"cannot connect to {where}: {_first_line(exc)}") from None
        try:
            yield
        finally:
            ray.shutdown()
    finally:
        _restore_env(saved)


def _restore_env(saved: dict) -> None:
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


_GCS_PROBE = """
import sys
try:
    import ray._raylet
    if sys.argv[2] == "auto":  # as ray.init does for auto: use a local token if there is one
        try:
            from ray._private.authentication.authentication_token_setup import (
                maybe_enable_token_auth_if_token_available)
            maybe_enable_token_auth_if_token_available(warn_if_disabled=False)
        except Exception:
            pass
    ray._raylet.GcsClient(address=sys.argv[1])
except Exception as exc:
    sys.exit(3 if "Authentication" in type(exc).__name__ else 1)
"""


def check_ray_address(address: str, timeout_s: float = 5.0) -> str:
    """The address to give ray.init, after checking, within seconds, that a Ray head answers there:
    ray.init itself retries an unreachable or non-Ray address for minutes."""
    kind, host, port = split_address(address, "ray_address (--address)")
    auto = kind == "auto"
    if auto:
        try:
            from ray._private.services import canonicalize_bootstrap_address
        except ImportError:  # private API moved: let ray.init look for itself
            return address
        try:
            found = canonicalize_bootstrap_address("auto")
        except ConnectionError:
            found = None
        except Exception:
            return address
        if found is None:
            raise ExecutorError("--address auto: no running Ray cluster found on this machine (RAY_ADDRESS unset, "
                                "none started by `ray start`); start one with `ray start --head`, or pass HOST:6379")
        kind, host, port = split_address(found)
    elif kind == "gcs":
        try:  # ray.init maps 127.0.0.1/localhost to this node's address: probe what it will use
            from ray._private.services import resolve_ip_for_localhost

            host = resolve_ip_for_localhost(host)
        except Exception:
            pass
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except socket.gaierror as exc:
        raise ExecutorError(f"cannot reach Ray at {address}: unknown host {host!r} ({exc.strerror})") from None
    except (socket.timeout, TimeoutError):
        raise ExecutorError(f"cannot reach Ray at {address}: no answer from {host}:{port} within {timeout_s:g} s "
                            "(is the head node up, `ray start --head`, and the port open?)") from None
    except OSError as exc:
        raise ExecutorError(f"cannot reach Ray at {address}: {host}:{port}: {exc.strerror or exc} "
                            "(is `ray start --head` running there?)") from None
    if kind == "client":
        return address
    target = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    env = dict(os.environ, RAY_py_gcs_connect_timeout_s=str(int(timeout_s)),
               RAY_gcs_rpc_server_connect_timeout_s=str(int(timeout_s)))
    try:  # in a subprocess: the GCS client's timeouts are read from the environment once per process
        rc = subprocess.run([sys.executable, "-c", _GCS_PROBE, target, "auto" if auto else kind], env=env,
                            capture_output=True, timeout=6 * timeout_s + 30).returncode
    except subprocess.TimeoutExpired:
        rc = 1
    if rc == 3:
        raise ExecutorError(f"cannot connect to Ray at {address}: the cluster requires token authentication; "
                            "export RAY_AUTH_MODE=token with the cluster's token in ~/.ray/auth_token (or "
                            "RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH), as on every node (see docs/sharing.md)")
    if rc != 0:
        raise ExecutorError(f"cannot connect to Ray at {address}: {host}:{port} accepts connections but no Ray "
                            "GCS answers there (wrong port? the head's GCS port is 6379 by default)")
    return "auto" if auto else target  # auto: ray.init then also picks up the local token
