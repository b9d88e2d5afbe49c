"""Run one benchmark job in a fresh Python process: the protocol between ``run_isolated`` (the
parent) and ``_child_main`` (the child), used by ``mela bench train`` and ``mela bench memory``
so that each configuration's imports, allocator state and peak memory are its own."""

from __future__ import annotations

import importlib
import tempfile
from collections.abc import Callable
from typing import Any

from melacli.errors import MelaError

Progress = Callable[[str], None]
"""Receives one progress message (str)."""

_MARK = "\x1emela-bench "
"""Prefix of the protocol lines a child writes on its stdout (other output is ignored)."""


def _child_main() -> None:
    """Entry point of a child process: read ``{"module", "fn", "kwargs"}`` as JSON on stdin,
    run ``module.fn(progress=..., **kwargs)``, write progress, then the result (with this
    process's peak RSS) or the error, as marked JSON lines on stdout."""
    import json
    import sys
    import traceback

    out = sys.stdout

    def send(kind: str, payload: Any) -> None:
        out.write(_MARK + json.dumps([kind, payload]) + "\n")
        out.flush()

    try:
        job = json.loads(sys.stdin.read())
        func = getattr(importlib.import_module(job["module"]), job["fn"])
        result = func(progress=lambda msg: send("progress", msg), **job["kwargs"])
        from melacli.train.runtime import peak_rss_mb

        result["peak_rss_mb"] = peak_rss_mb()
        send("result", result)
    except MelaError as e:
        send("mela_error", str(e))
    except BaseException as e:  # noqa: BLE001 - reported to the parent, which re-raises
        send("error", f"{type(e).__name__}: {e}\n{traceback.format_exc()}")


def run_isolated(
    module: str,
    fn: str,
    kwargs: dict[str, Any],
    progress: Progress | None = None,
    label: str = "",
) -> dict[str, Any]:
    """Run ``module.fn(progress=..., **kwargs)`` in a fresh Python process (``sys.executable``;
    a plain subprocess, so callers need no ``__main__`` guard); its result dict (JSON) gains
    ``peak_rss_mb``, that process's peak resident memory (MiB). Progress messages are passed to
    ``progress`` prefixed with ``label``. Errors are re-raised here: a :class:`MelaError` as
    itself, anything else as RuntimeError with the child's traceback."""
    import json
    import subprocess
    import sys

    code = "from melacli.bench.isolated import _child_main; _child_main()"
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            [sys.executable, "-c", code],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
        try:
            assert proc.stdin is not None and proc.stdout is not None
            proc.stdin.write(json.dumps({"module": module, "fn": fn, "kwargs": kwargs}))
            proc.stdin.close()
            outcome: tuple[str, Any] | None = None
            for line in proc.stdout:
                if not line.startswith(_MARK):
                    continue
                kind, payload = json.loads(line[len(_MARK) :])
                if kind == "progress":
                    if progress is not None:
                        progress(f"{label}{payload}")
                else:
                    outcome = (kind, payload)
            proc.wait()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if outcome is None:
            err.seek(0)
            tail = err.read()[-2000:]
            raise RuntimeError(
                f"{label or fn}benchmark process exited ({proc.returncode}) without a result:"
                f"\n{tail}"
            )
    kind, payload = outcome
    if kind == "result":
        return payload
    if kind == "mela_error":
        raise MelaError(payload)
    raise RuntimeError(f"{label or fn}{payload}")
