"""The tree is ruff-clean under ``ruff.toml``, every ``# noqa`` says why, and test modules have names of their own."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: A noqa comment, its rule codes, then the reason; one without codes or without a reason is refused.
NOQA = re.compile(r'#\s*noqa\b(?P<codes>:\s*[A-Z]+[0-9]+(?:\s*,\s*[A-Z]+[0-9]+)*)?(?P<rest>.*)$')


def _ruff() -> list[str]:
    exe = Path(sys.executable).with_name('ruff')
    if exe.is_file():
        return [str(exe)]
    if shutil.which('ruff'):
        return ['ruff']
    pytest.skip('ruff is not installed (the test extra installs it)')


def test_ruff_is_clean() -> None:
    proc = subprocess.run([*_ruff(), 'check', '--no-cache', '--output-format', 'concise', '.'], cwd=ROOT,
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _tracked_python() -> list[Path]:
    out = subprocess.run(['git', 'ls-files', '*.py'], cwd=ROOT, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        pytest.skip('not a git checkout')
    return [ROOT / p for p in out.stdout.split()]


def test_every_noqa_names_its_rule_and_reason() -> None:
    bare = []
    for path in _tracked_python():
        if path == Path(__file__).resolve():
            continue  # its strings are the examples below
        for n, line in enumerate(path.read_text(encoding='utf-8').splitlines(), 1):
            m = NOQA.search(line)
            if m and (not m['codes'] or len(m['rest'].strip(' -#')) < 8):
                bare.append(f'{path.relative_to(ROOT)}:{n}: {line.strip()}')
    assert not bare, 'a noqa without a rule or without its reason:\n' + '\n'.join(bare)


def test_the_noqa_pattern_tells_a_reason_from_none() -> None:
    ok = "import rclpy  # noqa: PLC0415 -- optional, loaded on use"
    assert NOQA.search(ok)['codes'] and len(NOQA.search(ok)['rest'].strip(' -#')) >= 8
    for bad in ('import x  # noqa', 'import x  # noqa: E402', 'import x  # noqa: E402, F401 '):
        m = NOQA.search(bad)
        assert not m['codes'] or len(m['rest'].strip(' -#')) < 8, bad


def test_every_test_module_has_a_name_of_its_own() -> None:
    """pytest imports test modules by their basename (no packages here): two of one name fail the whole collection."""
    seen: dict[str, list[str]] = {}
    for path in sorted((ROOT / 'test').rglob('test_*.py')):
        if 'node_modules' not in path.parts:
            seen.setdefault(path.name, []).append(str(path.relative_to(ROOT)))
    assert not {name: paths for name, paths in seen.items() if len(paths) > 1}
