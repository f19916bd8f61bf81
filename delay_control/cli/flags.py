"""The flags several subcommands share, each defined once; a subcommand adds those it takes.

A subcommand may give a shared flag its own help or default (``sweep``'s ``--duration`` shortens every
cell); name, type and choices stay the ones here.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from delay_control.core.controllers import POLICIES
from delay_control.core.laws import KINDS

def delay_or_auto(text: str) -> float | str:
    """An argparse type: seconds, or ``auto`` (the delay estimated online)."""
    if text.strip().lower() == 'auto':
        return 'auto'
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number of seconds nor auto: {text!r}') from None


#: name -> (option strings, add_argument keywords)
FLAGS: dict[str, tuple[tuple[str, ...], dict[str, Any]]] = {
    'config': (('--config',), {'type': Path, 'help': 'ROS parameter file (default: config/default.yaml)'}),
    'controller': (('--controller',), {'choices': KINDS, 'help': 'control law (overrides the config)'}),
    'delay': (('--delay',), {'type': float, 'metavar': 'S',
                             'help': 'actual input delay, s (the predictor assumes it too)'}),
    'assumed_delay': (('--assumed-delay',), {'type': delay_or_auto, 'metavar': 'S|auto',
                                             'help': 'delay the predictor assumes, s; auto: measured online from the '
                                                     'applied effort, starting from the configured one'}),
    'duration': (('--duration',), {'type': float, 'metavar': 'S', 'help': 'length of the run, s'}),
    'b_scale': (('--b-scale',), {'type': float, 'metavar': 'PCT', 'help': 'elementwise change of B, %% (pd_ctr)'}),
    'torque_policy': (('--torque-policy',), {'choices': POLICIES,
                                             'help': 'at a torque limit: abort (the paper) or clamp'}),
    'clock': (('--clock',), {'choices': ('wall', 'lockstep'),
                             'help': 'wall clock at 1 kHz, or lockstep sim time (default: experiment.clock of the '
                                     'config)'}),
    'startup_timeout': (('--startup-timeout',), {'type': float, 'default': 60.0, 'metavar': 'S',
                                                 'help': 'longest wait for the nodes to come up and connect '
                                                         '(default 60)'}),
    'quiet': (('--quiet', '-q'), {'action': 'store_true', 'help': 'no progress line on stderr'}),
}

#: The flags that make one experiment of a config file (``sim``; ``run`` takes the first five).
EXPERIMENT = ('config', 'controller', 'delay', 'assumed_delay', 'duration', 'b_scale', 'torque_policy')


def add(p: argparse.ArgumentParser, *names: str, **changes: dict[str, Any]) -> None:
    """Add the shared flags ``names`` to ``p``; ``changes[name]`` replaces keywords of one (help, default)."""
    for name in names:
        options, kwargs = FLAGS[name]
        p.add_argument(*options, **{**kwargs, **changes.get(name, {})})


#: experiment flag -> the keyword of ``configs.with_flags`` (and ``run.plan.make_plan``) it sets
_KEYWORDS = {'controller': 'controller', 'delay': 'delay', 'assumed_delay': 'assumed_delay', 'duration': 'duration',
             'b_scale': 'b_scale_percent', 'torque_policy': 'torque_policy'}


def experiment_flags(args: argparse.Namespace) -> dict[str, Any]:
    """The experiment flags a subcommand takes (but ``--config``), as keywords; ``None`` where not given."""
    return {kw: getattr(args, name) for name, kw in _KEYWORDS.items() if hasattr(args, name)}


def positive(text: str) -> float:
    """An argparse type: a number above zero."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f'must be positive, got {text}')
    return value
