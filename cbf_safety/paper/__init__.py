"""The paper's simulated examples (Sections III, IV and VI), run by ``cbf_safety paper NAME``.

Each example module has ``run(out: Path) -> dict``: it simulates with the core library, writes
its PNG figures into ``out`` and returns the content of ``out/NAME.json``
(``{"example": NAME, "runs": [{"gamma": ..., "min_barrier": ..., "violated": ...}], ...}``).
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Any

EXAMPLES = {
    'double-integrator': 'cbf_safety.paper.double_integrator',
    'single-integrator': 'cbf_safety.paper.single_integrator',
    'puma-wrist': 'cbf_safety.paper.puma_wrist',
    'puma-dynamics': 'cbf_safety.paper.puma_dynamics',
    'energy': 'cbf_safety.paper.energy',
}


def run_example(name: str, out: Path) -> tuple[dict[str, Any], Path]:
    """Run example ``name``, write ``out/NAME.json`` and return its content and path."""
    module = importlib.import_module(EXAMPLES[name])
    out.mkdir(parents=True, exist_ok=True)
    report = module.run(out)
    report = {'example': name, **{k: v for k, v in report.items() if k != 'example'}}
    path = out / f'{name}.json'
    path.write_text(json.dumps(report, indent=2, default=_jsonable) + '\n')
    return report, path


def _jsonable(value: Any) -> Any:
    """Turn numpy scalars and arrays into plain JSON values."""
    if hasattr(value, 'tolist'):
        return value.tolist()
    raise TypeError(f'not JSON serialisable: {type(value).__name__}')
