"""Training progress on the terminal: a rich live table when interactive, plain lines otherwise."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

SHOW = ("loss/critic", "loss/actor", "loss/smoothing", "alpha", "entropy", "q/mean")


class TrainProgress:
    """Receives metric rows from the trainer and shows them."""

    def __init__(self, console: Console) -> None:
        self.console = console
        self.live: Live | None = None
        self.interactive = console.is_terminal

    def update(self, row: dict[str, Any]) -> None:
        if not self.interactive:
            self.console.print(self._line(row), highlight=False, soft_wrap=True)
            return
        if self.live is None:
            self.live = Live(self._table(row), console=self.console, refresh_per_second=2)
            self.live.start()
        else:
            self.live.update(self._table(row))

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None

    @staticmethod
    def _f(v: Any) -> str:
        return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

    def _line(self, row: dict[str, Any]) -> str:
        ev = row.get("last_eval") or {}
        parts = [
            f"samples {row['samples']}/{row['total']}",
            f"{row['samples_per_s']:.0f}/s",
            f"return {self._f(row.get('train/return'))}",
            f"r/step {self._f(row.get('train/step_reward'))}",
        ]
        parts += [f"{k} {self._f(row.get(k))}" for k in SHOW if k in row]
        if ev:
            parts.append(f"eval success {ev.get('eval/success', float('nan')):.0%}")
        if "gate/entropy" in row:
            parts.append(f"gate entropy {row['gate/entropy']:.3f}/{row['gate/entropy_max']:.3f}")
        return " | ".join(parts)

    def _table(self, row: dict[str, Any]) -> Table:
        t = Table(title=f"training: {row['samples']}/{row['total']} samples", show_header=False)
        t.add_column("metric")
        t.add_column("value")
        pct = 100.0 * row["samples"] / max(row["total"], 1)
        t.add_row("progress", f"{pct:.1f} %  ({row['samples_per_s']:.0f} samples/s)")
        for k in ("train/return", "train/step_reward", "episodes", "updates", *SHOW):
            if k in row:
                t.add_row(k, self._f(row.get(k)))
        for k, v in row.items():
            if k.startswith("reward/"):
                t.add_row(k, self._f(v))
        for k, v in (row.get("last_eval") or {}).items():
            t.add_row(k, self._f(v))
        for k, v in row.items():
            if k.startswith("gate/"):
                t.add_row(k, self._f(v))
        return t
