"""No driver, perception or executor code may read the ground truth.

Truth (object poses, cap states) lives under ``mp/<cell>/truth/**`` for
evaluation.  Only the simulator (which publishes it), the recorder (which keeps
everything for later evaluation) and evaluation code may name it.  This test
reads every service's source: a service that subscribes to or queries truth, or
touches the sim's MjData of objects, fails here with the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The only service packages allowed to name the truth key space.
ALLOWED = {"sim", "recorder", "experiment"}
FORBIDDEN_NAMES = {"truth", "TruthState", "ObjectTruth", "CapTruth", "TRUTH_PART"}


def _violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        name = None
        if isinstance(node, ast.Attribute) and node.attr in FORBIDDEN_NAMES:
            name = node.attr
        elif isinstance(node, ast.Name) and node.id in FORBIDDEN_NAMES:
            name = node.id
        elif isinstance(node, ast.alias) and node.name.split(".")[-1] in FORBIDDEN_NAMES:
            name = node.name
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and "/truth" in node.value:
            name = repr(node.value)
        if name:
            where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
            found.append(f"{where}:{node.lineno}: {name}")
    return found


def service_sources() -> list[Path]:
    return [p for p in (ROOT / "services").rglob("*.py")
            if p.relative_to(ROOT / "services").parts[0] not in ALLOWED]


def test_there_are_services_to_check():
    assert len(service_sources()) >= 2


def test_no_service_reads_truth():
    violations = [v for p in service_sources() for v in _violations(p)]
    assert not violations, "services that must not read truth name it:\n" + "\n".join(violations)


def test_the_checker_catches_a_truth_reader(tmp_path):
    bad = tmp_path / "reader.py"
    bad.write_text("from common import keys\nKEY = keys.truth('c', 'state')\nX = 'mp/c/truth/state'\n")
    assert len(_violations(bad)) == 2
