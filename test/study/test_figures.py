"""study --figures: a heat map for a 2-D grid, distributions for Monte Carlo, a line for a 1-D grid."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from delay_control.cli import main

pytest.importorskip('matplotlib')
pytest.importorskip('pyarrow')


@pytest.mark.parametrize(('doc', 'files'), [
    ({'grid': {'delay': [0.1, 0.2], 'b_scale_percent': [-75.0, 0.0, 50.0]}}, ['study_heatmap.png']),
    ({'grid': {'delay': [0.05]}, 'montecarlo': {'count': 12, 'draws': {
        'plant_sim.p2': {'dist': 'uniform', 'low': 0.15, 'high': 0.25}}}},
     ['study_along.png', 'study_distribution.png']),
])
def test_figures_fit_the_study(tmp_path: Path, capsys: pytest.CaptureFixture[str], doc: dict[str, object],
                               files: list[str]) -> None:
    spec = tmp_path / 'spec.yaml'
    doc = {'config': 'table2.yaml', 'duration': 12.0, **doc, 'chunk_size': 4}
    spec.write_text(yaml.safe_dump(doc, sort_keys=False))
    assert main(['study', str(spec), '--out', str(tmp_path / 'out'), '--figures', str(tmp_path / 'fig')]) == 0
    err = capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / 'fig').iterdir()) == files
    for name in files:
        assert f'wrote {tmp_path / "fig" / name}' in err
        assert (tmp_path / 'fig' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
