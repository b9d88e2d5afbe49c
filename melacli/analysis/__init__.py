"""The paper's analyses of a trained policy (``mela analyze``), each to one HDF5 file and PNGs.

- :mod:`~melacli.analysis.rollout`: the scripted scenario and the policy's parts on its states;
- :mod:`~melacli.analysis.skills`: motor-skill labels from the state (documented rule);
- :mod:`~melacli.analysis.gating`: Fig. 4A, table S1, fig. S12, fig. S21;
- :mod:`~melacli.analysis.tsne`: Fig. 4B-E;
- :mod:`~melacli.analysis.spectrum`: fig. S24;
- :mod:`~melacli.analysis.h5`: the atomic HDF5 writer (schema version, mela version, config).

Heavy modules are imported by the callers, so importing this package stays cheap.

May import :mod:`melacli.errors`, :mod:`melacli.checkpoint`, :mod:`melacli.env` and
:mod:`melacli.export`; never train, eval, bench or the CLI.
"""

from __future__ import annotations

from typing import Any


def pyplot() -> Any:
    """matplotlib.pyplot on the headless Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
