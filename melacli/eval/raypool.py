"""``mela eval --backend ray``: the episodes as Ray tasks across a cluster (or a local Ray).

Each episode is one task of one CPU calling the same worker entry as the local process pool
(:func:`melacli.eval.runner._job`), so an episode's result depends only on its seed, not on
where it runs: the summary and traces equal the local pool's. The policy is named by an
absolute path, so it must be readable at that path on every node (a shared file system); the
shipped policies and ``baseline`` are in the package and need nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from melacli.errors import MelaError


def _ray_job(job: tuple[str, dict[str, Any], str, int, int]) -> Any:
    """Task body: torch at one thread (as in the pool's initializer), then one episode."""
    from melacli.eval.runner import _init_worker, _job

    _init_worker()
    return _job(job)


def run_episodes(
    jobs: Sequence[tuple[str, dict[str, Any], str, int, int]],
    on_result: Callable[[Any], None],
    address: str | None = None,
    local_cpus: int | None = None,
) -> None:
    """Run every ``(scenario, params, policy, seed, episode)`` job as a Ray task and hand each
    :class:`~melacli.eval.rollout.EpisodeResult` to ``on_result`` as it arrives (any order).

    Ctrl-C cancels the tasks still waiting or running and re-raises; a task that fails or
    whose worker dies is a one-line MelaError (exit 1) naming how many episodes finished."""
    from melacli.raycluster import connected

    def absolute(spec: str) -> str:
        return str(Path(spec).resolve()) if Path(spec).exists() else spec

    jobs = [(s, p, absolute(pol), seed, i) for s, p, pol, seed, i in jobs]
    with connected(address, local_cpus) as ray:
        from ray.exceptions import RayError, RayTaskError

        task = ray.remote(num_cpus=1, max_retries=0)(_ray_job)
        pending = [task.remote(j) for j in jobs]
        done_n = 0
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    on_result(ray.get(ref))
                    done_n += 1
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        except RayTaskError as e:
            for ref in pending:
                ray.cancel(ref, force=True)
            cause = getattr(e, "cause", None)
            if isinstance(cause, MelaError):
                raise cause from None
            raise MelaError(
                f"--backend ray: an episode failed after {done_n} of {len(jobs)} episodes "
                f"({type(cause or e).__name__}: {str(cause or e).strip().splitlines()[-1][:200]})",
                exit_code=1,
            ) from None
        except RayError as e:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise MelaError(
                f"--backend ray: an eval worker died (killed or out of memory) after {done_n} of "
                f"{len(jobs)} episodes ({type(e).__name__})",
                exit_code=1,
            ) from None
