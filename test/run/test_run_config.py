"""What a run is told: flags over the config file, mode settings, and refusals before anything starts."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from delay_control import params
from delay_control.core.errors import ConfigError
from delay_control.cli import main as cli_main

from delay_control.run.plan import make_plan, write_params

from run_procs import write_config


def main(argv: list[str]) -> int:
    """``delay-control run ARGV``, in process."""
    return cli_main(['run', *argv])


def _children() -> set[int]:
    me = str(os.getpid())
    out = set()
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                if (d / 'stat').read_text().rsplit(')', 1)[1].split()[1] == me:
                    out.add(int(d.name))
            except (OSError, IndexError):
                pass
    return out


@pytest.mark.parametrize(('argv', 'needle'), [
    (['--delay', '-0.1'], 'delay'),
    (['--duration', '0'], 'duration'),
    (['--clock', 'lockstep', '--delay', '0.0505'], 'whole number of samples'),
    (['--plant', 'external', '--clock', 'lockstep'], '--plant external'),
    (['--exclude-topics', 'joint_states'], '/joint_states cannot be left out'),
])
def test_bad_flags_are_refused_before_anything_starts(tmp_path, capsys, argv, needle) -> None:
    before = _children()
    out = tmp_path / 'out'
    assert main([*argv, '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert 'delay-control run: error:' in err and needle in err, err
    assert not out.exists() and _children() == before


def test_unknown_controller_flag_is_refused_by_the_parser(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(['--controller', 'pidd', '--out', str(tmp_path / 'out')])
    assert exc.value.code == 2 and 'pidd' in capsys.readouterr().err
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize(('text', 'needle'), [
    ('predictor_controller:\n  ros__parameters:\n    controller: pdx\n', 'pdx'),
    ('predictor_controller:\n  ros__parameters:\n    pd_ctr:\n      kbb: [1.0, 1.0]\n', 'pd_ctr.kbb'),
    ('delay_relay:\n  ros__parameters:\n    delay: -0.05\n', 'delay'),
    ('plant_simm:\n  ros__parameters:\n    p1: 3.0\n', 'plant_simm'),
])
def test_bad_config_file_is_refused_naming_the_culprit(tmp_path, capsys, text, needle) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    before = _children()
    assert main(['--config', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert needle in err, err
    assert not (tmp_path / 'out').exists() and _children() == before


def test_flags_override_the_config_and_the_mode_sets_every_node(tmp_path) -> None:
    cfg = write_config(tmp_path / 'c.yaml', delay_relay={'delay': 0.02}, predictor_controller={'assumed_delay': 0.03})
    plan = make_plan(config=cfg, delay=0.1, clock='lockstep', duration=1.5, out=tmp_path / 'o')
    c = plan.config
    assert c['delay_relay']['delay'] == 0.1 and c['predictor_controller']['assumed_delay'] == 0.1  # follows --delay
    assert c['predictor_controller']['loop_delay'] == 0.0 and c['predictor_controller']['trigger'] == 'joint_states'
    assert c['plant_sim']['clock_mode'] == 'lockstep' and c['plant_sim']['max_steps'] == 1500
    assert c['delay_relay']['lockstep'] is True and c['trajectory_generator']['clock_mode'] == 'lockstep'
    assert [c[n]['use_sim_time'] for n in plan.nodes] == [False] * 4  # message-driven: time from the data
    assert all(c[n]['start_paused'] for n in plan.nodes)
    plan = make_plan(config=cfg, delay=0.1, assumed_delay=0.09, out=tmp_path / 'o')
    c = plan.config
    assert c['predictor_controller']['assumed_delay'] == 0.09 and c['predictor_controller']['loop_delay'] == 0.001
    assert c['plant_sim']['clock_mode'] == 'wall' and c['predictor_controller']['trigger'] == 'arrival'
    timer = write_config(tmp_path / 't.yaml', predictor_controller={'trigger': 'timer'})
    assert make_plan(config=timer, out=tmp_path / 'o').config['predictor_controller']['trigger'] == 'timer'
    lockstep_trigger = write_config(tmp_path / 'j.yaml', predictor_controller={'trigger': 'joint_states'})
    with pytest.raises(ConfigError, match='predictor_controller.trigger: joint_states'):
        make_plan(config=lockstep_trigger, clock='wall', out=tmp_path / 'o')
    # the file the nodes get reads back as the same configuration
    plan.out.mkdir()
    write_params(plan)
    assert params.load_params_file(plan.params_file) == {n: v for n, v in c.items()}


def test_external_plant_starts_no_plant_sim(tmp_path) -> None:
    plan = make_plan(plant='external', out=tmp_path / 'o')
    assert 'plant_sim' not in plan.nodes and plan.clock == 'wall'
    with pytest.raises(ConfigError, match='plant'):
        make_plan(plant='drive', out=tmp_path / 'o')


def test_a_step_up_of_the_relay_s_delay_past_the_plant_s_command_timeout_is_refused(tmp_path) -> None:
    # 50 -> 100 ms at 6 s: the relay releases nothing for 50 ms; the plant's default timeout is 50 ms
    step = {'delay_relay': {'delay_model': 'steps', 'delay': 0.05, 'delay_schedule': [6.0, 0.1]}}
    with pytest.raises(ConfigError, match=r'up by 50 ms.*plant_sim.command_timeout \(0.05 s\).*at least 0.06 s'):
        make_plan(overrides=step, out=tmp_path / 'o')
    ok = make_plan(overrides={**step, 'plant_sim': {'command_timeout': 0.06}}, out=tmp_path / 'o')
    assert ok.config['plant_sim']['command_timeout'] == 0.06
    make_plan(overrides=step, plant='external', out=tmp_path / 'o')  # a drive's own timeout is not ours to know
    make_plan(overrides={'delay_relay': {**step['delay_relay'], 'delay_schedule': [6.0, 0.03]}},
              out=tmp_path / 'o')  # a step down leaves no gap
    make_plan(overrides={'delay_relay': {**step['delay_relay'], 'delay_model': 'drift'}}, out=tmp_path / 'o')
