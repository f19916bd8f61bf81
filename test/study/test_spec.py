"""Study specs: names and values checked against the parameter declarations, one line and exit 2 for a bad one."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from delay_control.cli import main
from delay_control.core.errors import ConfigError
from delay_control.study import spec as study_spec
from delay_control.study.plan import SpecPlan


def _spec(**doc: object) -> study_spec.StudySpec:
    return study_spec.from_dict({'config': 'table2.yaml', 'grid': {'delay': [0.1]}, **doc})


def test_a_misspelt_parameter_is_refused_naming_the_valid_ones() -> None:
    with pytest.raises(ConfigError) as err:
        _spec(grid={'plant_sim.fdd[0]': [5.0]})
    msg = str(err.value)
    assert "unknown study parameter 'plant_sim.fdd[0]'" in msg and 'did you mean' in msg
    assert 'plant_sim.fd' in msg and 'predictor_controller.pd_ctr.kb' in msg and 'plant_sim.sensing.torque_noise' in msg
    # a parameter the offline loop does not read is no axis either
    with pytest.raises(ConfigError, match='unknown study parameter .plant_sim.command_timeout.'):
        _spec(grid={'plant_sim.command_timeout': [0.1]})


@pytest.mark.parametrize(('doc', 'message'), [
    ({'grid': {'delay': []}}, 'grid axis delay is empty'),
    ({'grid': {'delay': {'range': [0.0, 0.1]}}}, r'give a list, or \{range'),
    ({'grid': {'delay': [20.0]}}, r'delay must be in \[0, 10\], got 20.0'),
    ({'grid': {'plant_sim.fd[2]': [1.0]}}, 'has no element 2'),
    ({'montecarlo': {'count': 3, 'draws': {'plant_sim.p1': {'dist': 'uniform'}}}}, 'missing low, high'),
    ({'montecarlo': {'count': 3, 'draws': {'plant_sim.p1': {'dist': 'normal', 'mean': 3.0, 'std': 0.0}}}},
     'std must be positive'),
    ({'montecarlo': {'count': 3, 'draws': {'plant_sim.p1': {'dist': 'uniform', 'low': -1.0, 'high': 1.0}}}},
     r'draws reach -1: plant_sim.p1 \(|p1 must be in'),
    ({'montecarlo': {'count': 3, 'draws': {'plant_sim.p1': {'dist': 'beta', 'a': 1}}}}, 'dist must be one of'),
    ({'controllers': ['pd_crt']}, 'controllers must be a non-empty list of'),
    ({'torque_policy': 'ignore'}, 'torque_policy must be one of clamp, abort'),
    ({'grid': {'delay': [0.1]}, 'gird': {}}, "unknown study key 'gird'"),
    ({'grid': {'delay': [0.1], 'delay_relay.delay': [0.2]}}, 'delay_relay.delay is set twice'),
    ({'grid': {'delay': {'range': [0.01, 0.2], 'count': 2000}}, 'montecarlo': {'count': 1000}},
     'the study has 2000000 runs, past the limit of 1000000'),
])
def test_bad_specs_are_refused_with_what_is_wrong(doc: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _spec(**doc)


def test_the_run_limit_can_be_raised() -> None:
    doc = {'grid': {'delay': {'range': [0.01, 0.2], 'count': 20}}, 'montecarlo': {'count': 10}}
    with pytest.raises(ConfigError, match='past the limit of 100'):
        _spec(**doc, max_runs=100)
    assert _spec(**doc, max_runs=200).runs == 200
    assert study_spec.from_dict({'config': 'table2.yaml', **doc, 'max_runs': 100}, max_runs=1000).runs == 200


def test_a_bad_spec_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump({'grid': {'delay': []}}))
    assert main(['study', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f'delay-control study: error: {path}: grid axis delay is empty']
    assert not (tmp_path / 'out').exists()


def test_runs_follow_the_spec_axes_and_the_assumed_delay_follows_the_delay() -> None:
    s = _spec(grid={'delay': [0.05, 0.1], 'plant_sim.fd[1]': {'range': [1.0, 2.0], 'count': 3}},
              controllers=['pd_ctr', 'pid_ctr'])
    assert s.shape == (2, 2, 3, 1) and s.runs == 12
    runs = SpecPlan.of(s).experiments(0, 12)
    row, _, exp = runs[7]  # C order: controller, delay, fd[1]
    assert row == {'controller': 'pid_ctr', 'delay_relay.delay': 0.05, 'plant_sim.fd[1]': 1.5}
    assert exp.controller.kind == 'pid_ctr' and exp.delay == 0.05 and exp.controller.assumed_delay == 0.05
    assert exp.arm.fd == (5.3, 1.5) and exp.controller.torque_policy == 'abort'
    # Table 3's key as an axis: the assumed delay off the actual one
    s3 = _spec(grid={study_spec.DELAY_ERROR: [-50.0, 20.0]})
    assert [e.controller.assumed_delay for _, _, e in SpecPlan.of(s3).experiments(0, 2)] == pytest.approx([0.05, 0.12])


def test_draws_and_seeds_depend_on_the_run_index_only() -> None:
    s = _spec(montecarlo={'count': 50, 'seed': 7, 'draws': {
        'plant_sim.p1': {'dist': 'uniform', 'low': 3.0, 'high': 4.0},
        'plant_sim.fs[0]': {'dist': 'normal', 'mean': 8.45, 'std': 5.0, 'low': 7.0, 'high': 9.0}}})
    plan = SpecPlan.of(s)
    whole = plan.experiments(0, 50)
    parts = plan.experiments(20, 30)
    assert [(r, sd) for r, sd, _ in whole[20:30]] == [(r, sd) for r, sd, _ in parts]
    p1 = [r['plant_sim.p1'] for r, _, _ in whole]
    fs = [r['plant_sim.fs[0]'] for r, _, _ in whole]
    assert all(3.0 <= v <= 4.0 for v in p1) and len(set(p1)) == 50
    assert all(7.0 <= v <= 9.0 for v in fs)  # redrawn into the given range
    assert [e.arm.p1 for _, _, e in whole] == p1
    other = SpecPlan.of(_spec(montecarlo={'count': 50, 'seed': 8, 'draws': {
        'plant_sim.p1': {'dist': 'uniform', 'low': 3.0, 'high': 4.0}}})).experiments(0, 50)
    assert [r['plant_sim.p1'] for r, _, _ in other] != p1


def test_the_readme_s_example_spec_and_doc_s_study_are_valid() -> None:
    root = Path(__file__).resolve().parents[2]
    text = (root / 'README.md').read_text(encoding='utf-8')
    block = text[text.index('```yaml\nname: PD+CTR, delay x B error') + len('```yaml\n'):]
    s = study_spec.from_dict(yaml.safe_load(block[:block.index('```')]))
    assert s.shape == (1, 19, 19, 100) and s.fixed[0][0].label == 'plant_sim.fd[0]'
    doc = study_spec.load(root / 'doc' / 'study_delay_b.yaml')
    assert doc.runs == 361 and doc.axes == ['controller', 'delay_relay.delay', 'predictor_controller.b_scale_percent']
