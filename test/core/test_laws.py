"""The law table is the one declaration: the parameters, the packing and the C library follow it."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from delay_control import params
from delay_control.core import _native, backend, delay_estimator, laws, layout_header, replay
from delay_control.core.controllers import ControllerSpec

C_SOURCE = Path(_native.__file__).with_name('_kernels.c')


def test_the_build_reads_the_same_constants_as_the_import() -> None:
    """``setup.py`` reads the layout from the syntax (no numpy at build time): it must be what Python runs."""
    read = layout_header.layout()
    imported = {**laws.LAYOUT, **{k: getattr(mod, k) for mod in (replay, delay_estimator) for k in read
                                  if hasattr(mod, k)}}
    assert read == imported
    assert set(laws.LAYOUT) <= set(read) and {'P_SKIP', 'NOT_REPRODUCED', 'LAW_PD_CTR', 'NG', 'S_W2'} <= set(read)
    assert {'E_SIZE', 'ES_NOEXC', 'EB_SCRATCH', 'NE', 'NES', 'NEB', 'LAG'} <= set(read)
    assert sorted(law.code for law in laws.LAWS.values()) == list(range(len(laws.LAWS)))


def test_a_layout_the_syntax_reader_cannot_evaluate_is_refused() -> None:
    with pytest.raises(ValueError, match='int or range'):
        layout_header.read_layout('G_X = 1 + 2\n', ('G_',))
    assert layout_header.read_layout('G_A, G_B = range(3, 5)\nOTHER = 1\n', ('G_',)) == {'G_A': 3, 'G_B': 4}


def test_parameters_come_from_the_table() -> None:
    decl = {p.name: p for p in params.NODE_PARAMS['predictor_controller']}
    for kind, law in laws.LAWS.items():
        for g in law.gains:
            p = decl[f'{kind}.{g.name}']
            assert p.default == list(g.default) and g.description in p.description and (p.lo, p.hi) == (g.lo, g.hi)
    assert decl['controller'].choices == laws.KINDS


def test_pack_puts_each_gain_in_its_slot_by_name() -> None:
    """Gains given in any order land in the slots the table names; the kind's code leads the row."""
    for kind, law in laws.LAWS.items():
        values = {g.name: (10.0 * i + 1.0, 10.0 * i + 2.0) for i, g in enumerate(law.gains)}
        row = ControllerSpec(kind, dict(reversed(values.items()))).pack(0.001)
        assert row[laws.G_KIND] == law.code and row.size == laws.NG
        for g in law.gains:
            assert (row[g.slot], row[g.slot + 1]) == values[g.name]


def _build(directory: Path, layout: dict[str, int]) -> Path:
    """Compile ``_kernels.c`` with the header of ``layout`` into ``directory``."""
    directory.mkdir()
    (directory / layout_header.HEADER).write_text(layout_header.header(layout), encoding='utf-8')
    lib_path = directory / '_kernels.so'
    subprocess.run(['cc', '-O0', '-std=c99', '-shared', '-fPIC', '-I', str(directory), str(C_SOURCE), '-o',
                    str(lib_path), '-lm'], check=True, capture_output=True, timeout=120)  # fmt: skip
    return lib_path


@pytest.mark.skipif(backend.BACKEND != 'native', reason='the C kernels are not built here')
@pytest.mark.skipif(shutil.which('cc') is None, reason='no C compiler')
def test_a_library_built_with_another_layout_is_refused(tmp_path: Path) -> None:
    """Kernels compiled from a layout that is not the table's do not load: two state slots swapped, an extra law."""
    swapped = layout_header.layout()
    swapped['S_W1'], swapped['S_W2'] = swapped['S_W2'], swapped['S_W1']
    with pytest.raises(OSError, match='disagree with delay_control/core on S_W1, S_W2; rebuild'):
        _native.load(_build(tmp_path / 'swapped', swapped))
    with pytest.raises(OSError, match='on LAW_EXTRA; rebuild'):
        _native.load(_build(tmp_path / 'extra', {**layout_header.layout(), 'LAW_EXTRA': 99}))
    # the library the table's layout builds loads, and reports the table's constants by name
    lib = _native.load(_build(tmp_path / 'same', layout_header.layout()))
    assert lib is not None and {k: v for k, v in _native.layout(lib).items() if k in laws.LAYOUT} == laws.LAYOUT


def test_an_unknown_code_aborts_rather_than_commanding() -> None:
    spec = ControllerSpec('pd', {'kb': (60.0, 6.0), 'alpha': (10.0, 10.0)})
    from delay_control.core.controllers import Controller

    c = Controller(spec, 0.001)
    c.gains[0, laws.G_KIND] = len(laws.LAWS)
    assert c.step(0.0, [0.1, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]).tolist() == [[0.0, 0.0]]
    assert c.aborted.tolist() == [True] and np.isnan(c.abort_time).tolist() == [False]
