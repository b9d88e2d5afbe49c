"""Ray, the optional scheduler behind ``mela sweep`` and ``mela eval --backend ray``.

mela does not schedule work across machines itself: it declares what each piece needs (CPUs)
and lets Ray place it, on a local Ray started here or on a running cluster (``--address`` or
``RAY_ADDRESS``). ``ray`` is an optional dependency (``pip install 'mela[cluster]'``) and is only
imported when one of those commands runs, never for ``mela --help``.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from types import ModuleType

from melacli.errors import MelaError

RAY_HINT = "ray: not installed; install the cluster extra: pip install 'mela[cluster]'"
"""The one-line error when the ``cluster`` extra is missing."""


def require_ray() -> ModuleType:
    """The ``ray`` module, or a one-line MelaError naming the extra when it is not installed."""
    try:
        import ray
    except ImportError:
        raise MelaError(RAY_HINT) from None
    return ray


@contextlib.contextmanager
def connected(address: str | None = None, local_cpus: int | None = None) -> Iterator[ModuleType]:
    """Yield ``ray``, connected: to the cluster at ``address`` (or ``$RAY_ADDRESS``), else to a
    new local Ray with ``local_cpus`` CPUs (default: all of this machine's). A Ray this process
    had already joined (a test's fixture, a notebook) is used as it is and left running; one
    started here is shut down on the way out."""
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    address = address or os.environ.get("RAY_ADDRESS") or None
    if local_cpus is not None and local_cpus < 1:
        raise MelaError(f"--cpus: {local_cpus} must be at least 1")
    kwargs: dict[str, object] = {
        "include_dashboard": False,
        "log_to_driver": False,  # the CLI owns the terminal; task errors come back as exceptions
        "logging_level": logging.WARNING,
    }
    if address is None:
        kwargs["num_cpus"] = local_cpus
        # Ray starts its workers at nice 15, so on a shared machine a sweep's runs yield to
        # everything else (measured: two cotrain runs at ~47 % CPU each beside one nice-19
        # process at 96 %); the local Ray's workers run at this process's priority instead
        kwargs["_system_config"] = {"worker_niceness": 0}  # an increment: 0 keeps ours
    try:
        ray.init(address=address, **kwargs)
    except ConnectionError as e:
        raise MelaError(
            f"--address: cannot reach a Ray cluster at {address} ({e}); start one with "
            "`ray start --head` or leave --address out for a local Ray"
        ) from None
    try:
        yield ray
    finally:
        ray.shutdown()


def largest_node_cpus(ray: ModuleType) -> float:
    """The CPU count of the cluster's largest live node: a task asking for more would wait
    forever, so per-task requests are capped to it."""
    cpus = [float(n["Resources"].get("CPU", 0.0)) for n in ray.nodes() if n.get("Alive")]
    return max(cpus, default=1.0)
