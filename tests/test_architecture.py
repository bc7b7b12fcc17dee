"""The layering docs/architecture.md describes, read from the code by scripts/draw_architecture.py:
no import cycle between modules, the contract imports nothing of the project, the controller core
only the contract, and no core part imports a node part at import time."""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'scripts'))
import draw_architecture as arch  # noqa: E402


def part_arrows() -> dict[str, dict[str, bool]]:
    """{part: {imported part: True if any of those imports runs at import time}}"""
    mods = arch.modules()
    arch.SUBPACKAGES.update(m for m, (_, init) in mods.items() if init and '.' in m)
    arrows = defaultdict(dict)
    for name, (path, init) in mods.items():
        for target, at_import in arch.imports(name, path, init, set(mods)):
            a, b = arch.part_of(name), arch.part_of(target)
            if a != b:
                arrows[a][b] = arrows[a].get(b, False) or at_import
    return arrows


def test_no_import_cycle_between_modules(capsys):
    assert arch.main(['--no-draw']) == 0, capsys.readouterr().out


def test_the_contract_and_the_controller_core_stand_on_nothing_else():
    arrows = part_arrows()
    assert arrows.get('regolith_contract', {}) == {}
    assert set(arrows['regolith_osc_controller']) == {'regolith_contract'}
    assert 'regolith_sim' not in ''.join(arrows['regolith_osc_controller.nodes'])


def test_cores_do_not_import_nodes_at_import_time():
    known_exceptions = set()  # none (until 2026-12-25 the recorder core took its option checks from nodes/)
    for part, targets in part_arrows().items():
        if part.endswith('.nodes'):
            continue
        for target, at_import in targets.items():
            if target.endswith('.nodes') and at_import:
                assert (part, target) in known_exceptions, f'{part} imports {target} at import time'
