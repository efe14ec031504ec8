"""Where the conditions of an experiment run: local processes, or tasks on a Ray cluster.

One unit of work is one condition (:func:`execute.run_condition`), whose result is the
``(TrainingLog, seconds)`` pair; the learning is seeded, so every backend gives the same
per-episode arrays for the same settings. Each backend prints a line to stderr per finished
condition, with its wall time (demonstrations and reducers included).

Ray is imported only here and only when ``--ray`` is given. Before it is imported, usage
statistics are switched off (``RAY_USAGE_STATS_ENABLED=0``); a local instance starts without
the dashboard, with token authentication, and with ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``,
which makes Ray take 127.0.0.1 as the node address, so that its GCS, raylet, worker and
runtime-env servers listen on loopback only (``ray.init(_node_ip_address='127.0.0.1')`` does
not: Ray replaces a loopback address by the machine's routable one).
"""

from __future__ import annotations

import math
import os
import re
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, Any

from idrrl_learner.errors import IdrrlError

if TYPE_CHECKING:
    from idrrl_learner.experiments.execute import RunSettings
    from idrrl_learner.experiments.registry import Condition, Experiment
    from idrrl_learner.runner import TrainingLog

Task = tuple['Experiment', 'Condition', 'RunSettings']
Result = tuple['TrainingLog', float]
OnResult = Callable[[int, Result], None]

# A TCP connection to the given address must open within this time (an unreachable host would
# otherwise keep ray.init waiting for minutes).
CONNECT_TIMEOUT_S = 5.0

# The packages a worker imports to run a condition (their parent directories go on a local
# instance's PYTHONPATH, in case the driver found them through sys.path alone, e.g. pytest).
_PROJECT_PACKAGES = ('idrrl_learner', 'idrrl_common', 'arm_sim')


class RayBackendError(IdrrlError):
    """Ray is missing, the cluster cannot be reached, or a task died."""


class QueueProgress:
    """``progress(n)`` of a condition in a worker process: finished episodes go to the
    parent's :class:`ProgressBoard` over a queue, at most every ``interval_s`` (a put per
    episode would cost more than a Mountain Car episode)."""

    def __init__(self, queue: Any, index: int, interval_s: float = 0.5) -> None:
        self.queue, self.index, self.interval_s = queue, index, interval_s
        self._pending = 0
        # The first call sends at once: time.monotonic() counts from the boot on Linux, so a
        # 0.0 start held the first report back on a machine up for less than interval_s.
        self._last = -math.inf

    def __call__(self, n: int) -> None:
        self._pending += int(n)
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self.flush()
            self._last = now

    def flush(self) -> None:
        if self._pending:
            self.queue.put((self.index, self._pending))
            self._pending = 0


class ProgressBoard:
    """One progress line per condition (tqdm: episodes, episodes/s, ETA) in the parent
    process, fed by the workers' :class:`QueueProgress` through ``queue`` on a thread."""

    def __init__(self, tasks: Sequence[Task], queue: Any, *, show: bool = True) -> None:
        from tqdm import tqdm

        self.queue = queue
        self.counts = [0] * len(tasks)
        self.bars = [tqdm(total=s.runs * s.episodes, desc=f'{e.name} {c.label}', unit='ep',
                          position=k, leave=False, mininterval=1.0, disable=not show)
                     for k, (e, c, s) in enumerate(tasks)]
        self._thread = threading.Thread(target=self._drain, name='progress', daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            index, n = item
            self.counts[index] += n
            self.bars[index].update(n)

    def close(self) -> None:
        self.queue.put(None)
        self._thread.join(timeout=10)
        for bar in self.bars:
            bar.close()


def timed_condition(exp: Experiment, cond: Condition, settings: RunSettings,
                    progress: Any = None,
                    ray_bar: bool = False) -> tuple[TrainingLog, float, float]:
    """``run_condition`` reporting its episodes to ``progress`` (or, with ``ray_bar``, to a
    Ray progress bar shown by the driver), and its wall time in seconds."""
    # Looked up at call time, so that a test's monkeypatch of execute.run_condition holds.
    from idrrl_learner.experiments import execute

    bar = None
    if ray_bar:
        from ray.experimental.tqdm_ray import tqdm as ray_tqdm
        bar = ray_tqdm(total=settings.runs * settings.episodes, desc=f'{exp.name} {cond.label}')
        progress = bar.update
    t0 = time.perf_counter()
    try:
        log, seconds = execute.run_condition(exp, cond, settings, show_progress=False,
                                             progress=progress)
    finally:
        if hasattr(progress, 'flush'):
            progress.flush()
        if bar is not None:
            bar.close()
    return log, seconds, time.perf_counter() - t0


def _report(exp: Experiment, cond: Condition, wall: float, done: int, total: int,
            where: str) -> None:
    print(f'idrrl-experiment: {exp.name}: {cond.label} finished in {wall:.1f} s '
          f'({done}/{total}, {where})', file=sys.stderr, flush=True)


def run_in_processes(pool: Executor, tasks: Sequence[Task],
                     on_result: OnResult | None = None, *,
                     show_progress: bool = True) -> list[Result]:
    """The conditions in a local process pool, reported (and passed to ``on_result`` with
    their index) as they finish; in condition order. Each condition's episodes show on a
    progress line of its own while it runs."""
    import multiprocessing

    results: list[Result | None] = [None] * len(tasks)
    with multiprocessing.Manager() as manager:
        queue = manager.Queue()
        board = ProgressBoard(tasks, queue, show=show_progress)
        futures = {pool.submit(timed_condition, *t, QueueProgress(queue, i)): i
                   for i, t in enumerate(tasks)}
        try:
            for done, fut in enumerate(as_completed(futures), start=1):
                i = futures[fut]
                log, seconds, wall = fut.result()
                result = results[i] = (log, seconds)
                if on_result is not None:
                    on_result(i, result)
                _report(tasks[i][0], tasks[i][1], wall, done, len(tasks), 'local process')
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
        finally:
            board.close()
    return [r for r in results if r is not None]


# --- Ray ------------------------------------------------------------------------------------

def _import_ray(local: bool) -> Any:
    os.environ['RAY_USAGE_STATS_ENABLED'] = '0'
    if local:
        # Read by ray._private.ray_constants at import time: the node address becomes
        # 127.0.0.1 (meant for macOS and Windows, where Ray runs single-node only).
        os.environ.setdefault('RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER', '0')
        # Token authentication (Ray's default for a new local instance), chosen explicitly so
        # that Ray does not warn about it; the token lives in ~/.ray/auth_token.
        os.environ.setdefault('RAY_AUTH_MODE', 'token')
    imported_before = 'ray' in sys.modules
    try:
        import ray
    except ImportError as err:
        msg = ('--ray needs the ray package (pinned in requirements.txt: '
               "run 'make setup' or pip install -r requirements.txt)")
        raise RayBackendError(msg) from err
    if local and imported_before:
        # Ray was imported before the variable was set (e.g. by the caller): the same effect
        # on the constant that services.get_node_ip_address reads at call time.
        from ray._private import ray_constants
        ray_constants.ENABLE_RAY_CLUSTER = os.environ[
            'RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER'].lower() in ('1', 'true')
    return ray


def _project_pythonpath() -> str:
    """The driver's PYTHONPATH with the directories holding the project's packages first."""
    import importlib.util

    dirs: list[str] = []
    for name in _PROJECT_PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            parent = str(Path(next(iter(spec.submodule_search_locations))).parent)
            if parent not in dirs:
                dirs.append(parent)
    dirs += [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p and p not in dirs]
    return os.pathsep.join(dirs)


def start_local(num_cpus: int) -> Any:
    """Start a local, loopback-only Ray instance with ``num_cpus`` CPUs; returns ``ray``."""
    ray = _import_ray(local=True)
    import logging

    # address='local': a new instance even where RAY_ADDRESS is set or `ray start` runs.
    ray.init(address='local', num_cpus=num_cpus, include_dashboard=False,
             logging_level=logging.WARNING,
             runtime_env={'env_vars': {'PYTHONPATH': _project_pythonpath()}})
    return ray


def _host_port(address: str) -> tuple[str, int] | None:
    """``host:port`` of ``address`` (``ray://`` optional), or None for 'auto' and the like."""
    rest = address.removeprefix('ray://')
    host, sep, port = rest.rpartition(':')
    if not sep or not port.isdigit():
        return None
    return host.strip('[]'), int(port)


def _bootstrap_address(address: str) -> tuple[str, int] | None:
    """Where ``ray.init(address=address)`` will connect: a Ray Client address as given; else
    Ray's own resolution ('auto' from RAY_ADDRESS or the cluster ``ray start`` recorded,
    localhost replaced by the node's address), or None if there is nothing to probe."""
    if '://' in address:
        return _host_port(address)
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except ImportError:   # a private helper of Ray (pinned): without it, the address as given
        return _host_port(address)
    try:
        resolved = canonicalize_bootstrap_address(address)
    except (ValueError, ConnectionError) as err:
        msg = f'cannot connect to the Ray cluster at {address!r}: {err}'
        raise RayBackendError(msg) from None
    return None if resolved is None else _host_port(resolved)


def connect(address: str) -> Any:
    """Connect to the Ray cluster at ``address`` ('auto', 'HOST:PORT' or 'ray://HOST:PORT').

    The address Ray will use must accept a TCP connection within :data:`CONNECT_TIMEOUT_S`:
    ``ray.init`` itself keeps retrying an unreachable GCS for minutes.
    """
    ray = _import_ray(local=False)
    hp = _bootstrap_address(address)
    if hp is not None:
        try:
            socket.create_connection(hp, timeout=CONNECT_TIMEOUT_S).close()
        except OSError as err:
            shown = '' if _host_port(address) == hp else f' ({hp[0]}:{hp[1]})'
            msg = (f'cannot reach the Ray cluster at {address!r}{shown}: {err} (is it running? '
                   "'ray start --head' on the head node; 'ray status' shows it)")
            raise RayBackendError(msg) from None
    import logging

    try:
        ray.init(address=address, logging_level=logging.WARNING)
    except (ConnectionError, ValueError, RuntimeError, TimeoutError) as err:
        msg = f'cannot connect to the Ray cluster at {address!r}: {err}'
        raise RayBackendError(msg) from None
    return ray


def run_on_ray(tasks: Sequence[Task], settings: RunSettings,
               on_result: OnResult | None = None) -> list[Result]:
    """One Ray task per condition, reported (and passed to ``on_result`` with their index)
    as they finish; results in condition order.

    Without ``settings.ray_address`` a local instance of ``settings.jobs`` CPUs is started, or
    the Ray instance this process already joined is used; the instance or connection this
    function made is shut down at the end. An IdrrlError raised in a task is raised here as
    itself.
    """
    # Ray's own 'local' means a new local instance: ours, loopback-only.
    address = None if settings.ray_address in (None, '', 'local') else settings.ray_address
    ray_module = sys.modules.get('ray')
    if address is None and ray_module is not None and ray_module.is_initialized():
        ray, owned = ray_module, False
    elif address is None:
        ray, owned = start_local(settings.jobs), True
    else:
        ray, owned = connect(address), True
    where = 'Ray' if address is None else f'Ray at {address}'
    try:
        remote = ray.remote(num_cpus=1)(timed_condition)
        refs = {remote.remote(*t, None, True): i for i, t in enumerate(tasks)}
        results: list[Result | None] = [None] * len(tasks)
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                i = refs[ready[0]]
                log, seconds, wall = _get(ray, ready[0], where)
                result = results[i] = (log, seconds)
                if on_result is not None:
                    on_result(i, result)
                _report(tasks[i][0], tasks[i][1], wall, len(tasks) - len(pending),
                        len(tasks), where)
        except BaseException:
            for ref in pending:
                ray.cancel(ref)
            raise
        return [r for r in results if r is not None]
    finally:
        if owned:
            ray.shutdown()


def _get(ray: Any, ref: Any, where: str) -> Any:
    from ray.exceptions import RayError, RayTaskError

    try:
        return ray.get(ref)
    except RayTaskError as err:
        if isinstance(err.cause, IdrrlError):
            raise err.cause from None
        # A worker without the project fails to unpickle the task's arguments (RaySystemError
        # naming the module) or, in the task, raises ModuleNotFoundError itself.
        missing = re.search(r"No module named '([^']+)'", str(err.cause))
        if missing:
            msg = (f'a worker of {where} cannot import {missing.group(1)!r}: every node needs '
                   'the same workspace and venv, with ray started inside it '
                   '(scripts/ws-env.sh ray start ...)')
            raise RayBackendError(msg) from None
        raise
    except RayError as err:
        # The worker or node died, the task could not be scheduled, ...
        msg = f'a task on {where} failed: {err}'
        raise RayBackendError(msg) from None
