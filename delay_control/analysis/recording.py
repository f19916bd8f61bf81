"""A recorded run as numpy arrays: the topics the analyses need, found and decoded in one pass.

:func:`load_recording` opens a bag (complete or cut short), finds the topics (names are
configurable; see :func:`resolve_topic`) and decodes them (:mod:`.series`).  The recorder's
contract: ``joint_states`` (JointState; effort = the torque applied over the period that *ended*
at the stamp), ``reference`` (JointTrajectory, one point, stamped for the time it is for),
``effort_command`` (Float64MultiArray, one per control step, ``joint_names`` order),
``effort_controller/commands`` (the relay's delayed output) and the configuration in the metadata.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from delay_control import params, topics
from delay_control.topics import ROLE_FLAGS
from delay_control.bag import Bag, open_bag
from delay_control.bag.messages.decoders import JOINT_STATE, POSITIONAL, TRAJECTORY

from .errors import AnalysisError, MissingTopicError, WrongTypeError
from .series import CommandSeries, JointSeries, read_topics

#: Nodes whose parameters may hold ``joint_names`` / ``rate_hz``, in the order they are looked up.
_SHARED_NODES = ('predictor_controller', 'plant_sim', 'trajectory_generator')


@dataclass(frozen=True)
class TopicNames:
    """Topic names of the four roles (relative or absolute) and which the user gave.

    Attributes:
        joint_states: Measured state (JointState).
        reference: Desired trajectory (JointTrajectory).
        command: The controller's output (Float64MultiArray).
        applied: What the plant receives, e.g. the relay's output (Float64MultiArray).
        explicit: Roles whose name was given on the command line (no fallback by type then).
    """

    joint_states: str = topics.ROLE_NAMES['joint_states']
    reference: str = topics.ROLE_NAMES['reference']
    command: str = topics.ROLE_NAMES['command']
    applied: str = topics.ROLE_NAMES['applied']
    explicit: frozenset[str] = frozenset()

    def name(self, role: str) -> str:
        """The configured name of ``role``."""
        return str(getattr(self, role))


#: Message type of each role (the registry's).
ROLE_TYPES = topics.ROLE_TYPES


@dataclass
class Recording:
    """What :func:`load_recording` read from one bag.

    Attributes:
        path: The bag.
        bag: The opened bag (summary, truncation reports, stored configuration).
        config: The stored configuration ``{node: {param: value}}`` or ``None``.
        joints: The analysed joints (columns of ``states`` and ``reference``).
        joints_from: Where ``joints`` came from (``--joint-names``, ``reference``, ``config``, ``joint_states``).
        states: The measured states.
        reference: The reference, if read.
        command: The controller's commands, if in the bag.
        applied: The applied commands (relay output), if in the bag.
        topics: Role -> resolved topic name (``None``: not in the bag).
        load_seconds: Wall time spent reading and decoding.
    """

    path: Path
    bag: Bag
    config: dict[str, Any] | None
    joints: list[str]
    joints_from: str
    states: JointSeries
    reference: JointSeries | None
    command: CommandSeries | None
    applied: CommandSeries | None
    topics: dict[str, str | None] = field(default_factory=dict)
    load_seconds: float = 0.0

    @property
    def name(self) -> str:
        """Short name of the bag (its directory or file name)."""
        path = self.path.parent if self.path.name == 'metadata.yaml' else self.path
        return path.stem if path.suffix == '.mcap' else path.name

    @property
    def command_joints(self) -> list[str]:
        """Joint of each command column: ``joint_names`` of the configuration, else the analysed joints."""
        names = config_joint_names(self.config)
        return names if names is not None else list(self.joints)

    def command_columns(self, series: CommandSeries) -> np.ndarray:
        """``series.data`` reordered to the analysed joints (NaN where a column is absent)."""
        names = self.command_joints
        out = np.full((len(series), len(self.joints)), np.nan)
        for j, joint in enumerate(self.joints):
            if joint in names and names.index(joint) < series.data.shape[1]:
                out[:, j] = series.data[:, names.index(joint)]
        return out


# -- configuration access ---------------------------------------------------------------


def _shared(config: Mapping[str, Any] | None, name: str) -> Any:
    # keys as rcl reads them (node, /ns/node, /**, ...): params.config_values
    for node in _SHARED_NODES:
        value = params.config_values(config, node).get(name)
        if value is not None:
            return value
    return None


def config_joint_names(config: Mapping[str, Any] | None) -> list[str] | None:
    """``joint_names`` of the stored configuration, or ``None``."""
    names = _shared(config, 'joint_names')
    if isinstance(names, (list, tuple)) and names and all(isinstance(n, str) for n in names):
        return list(names)
    return None


def config_rate_hz(config: Mapping[str, Any] | None) -> float | None:
    """``rate_hz`` of the stored configuration, or ``None``."""
    rate = _shared(config, 'rate_hz')
    return float(rate) if isinstance(rate, (int, float)) and not isinstance(rate, bool) and rate > 0 else None


def stored_config(bag: Bag) -> dict[str, Any] | None:
    """The bag's configuration if it is a ``{node: {param: value}}`` mapping, else ``None``."""
    config = bag.config
    return config if isinstance(config, dict) else None


# -- topics -----------------------------------------------------------------------------


def resolve_topic(bag: Bag, name: str, msgtype: str, *, explicit: bool = False) -> str | None:
    """Find the topic a name means in ``bag``.

    In order: the name as given; with or without a leading ``/``; a topic that
    ends in ``/name`` (a namespaced recording), preferring one of ``msgtype``;
    unless the name was given explicitly, the only topic of ``msgtype`` (bags of
    other tools, e.g. ``/arm/setpoint``).

    Returns:
        The topic name in the bag, or ``None``.
    """
    topics = bag.topics
    bare = name.strip('/')
    for cand in (name, '/' + bare, bare):
        if cand in topics:
            return cand
    suffix = [t for t in topics if t.endswith('/' + bare)]
    typed = [t for t in suffix if topics[t].msgtype == msgtype]
    if len(typed) == 1:
        return typed[0]
    if len(suffix) == 1:
        return suffix[0]
    if not explicit and msgtype in (JOINT_STATE, TRAJECTORY):
        same = [t for t, info in topics.items() if info.msgtype == msgtype]
        if len(same) == 1:
            return same[0]
    return None


def _listing(bag: Bag) -> str:
    return ', '.join(f'{t} ({i.msgtype}, {i.message_count})' for t, i in sorted(bag.topics.items())) or 'none'


def _resolve(bag: Bag, topics: TopicNames, role: str, required: bool) -> str | None:
    name, msgtype = topics.name(role), ROLE_TYPES[role]
    # a topic named on the command line must be there, even for an optional role
    required = required or role in topics.explicit
    found = resolve_topic(bag, name, msgtype, explicit=role in topics.explicit)
    if found is None:
        if required:
            msg = (f'bag {bag.path} has no {role.replace("_", " ")} topic {name!r} ({msgtype}); '
                   f'topics: {_listing(bag)}; name it with {ROLE_FLAGS[role]}')
            raise MissingTopicError(msg)
        return None
    info = bag.topics[found]
    if info.msgtype != msgtype:
        msg = (f'topic {found} of bag {bag.path} has type {info.msgtype or "unknown"}, not {msgtype} '
               f'(needed as the {role.replace("_", " ")} topic; name another with {ROLE_FLAGS[role]})')
        if required:
            raise WrongTypeError(msg)
        return None
    if info.message_count == 0:
        if required:
            raise MissingTopicError(f'topic {found} of bag {bag.path} holds no messages (needed as {role})')
        return None
    return found


# -- joints -----------------------------------------------------------------------------


def _positional(name: str) -> bool:
    return name == POSITIONAL.format(name[1:]) and name[1:].isdigit()


def _name_columns(reference: JointSeries, names: list[str] | None, source: str) -> JointSeries:
    """A reference without joint_names, its columns named ``names`` (the configuration's order)."""
    if not names:
        raise AnalysisError(f'no joint names: the reference ({reference.topic}) names no joint and the bag stores no '
                            'configuration with joint_names; name them with --joint-names')
    if len(names) != len(reference.joints):
        raise AnalysisError(f'the reference ({reference.topic}) names no joint and has {len(reference.joints)} '
                            f'columns, but {source} names {len(names)} joints ({", ".join(names)})')
    return JointSeries(reference.topic, list(names), reference.stamp, reference.log_time, reference.position,
                       reference.velocity, reference.extra)


def _pick_joints(
    states: JointSeries, reference: JointSeries | None, given: Sequence[str] | None, config: Mapping[str, Any] | None
) -> tuple[list[str], str]:
    # The links: --joint-names, else the reference's joint_names (what the arm is asked to do),
    # else the stored configuration's, else the joint_states joints (no reference, no config).
    if given:
        joints, source = list(given), '--joint-names'
    elif reference is not None and reference.joints:
        joints, source = list(reference.joints), 'reference'
    elif (names := config_joint_names(config)) is not None:
        joints, source = names, 'config'
    elif reference is None and states.joints:
        return list(states.joints), 'joint_states'
    else:
        raise AnalysisError(f'no joint names: the reference ({reference.topic if reference else "-"}) names no '
                            'joint and the bag stores no configuration with joint_names; name them with --joint-names')
    hint = {'config': ' (from the stored configuration; override with --joint-names)',
            'reference': " (the reference's joint_names; override with --joint-names)"}.get(source, '')
    for series, what in ((states, 'joint_states'), (reference, 'reference')):
        if series is None:
            continue
        missing = [j for j in joints if j not in series.joints]
        if missing:
            msg = (f'joint(s) {", ".join(missing)} not in {what} topic {series.topic} '
                   f'(it has {", ".join(series.joints) or "no joint names"}){hint}')
            raise AnalysisError(msg)
    return joints, source


def load_recording(
    path: str | os.PathLike[str],
    *,
    topics: TopicNames | None = None,
    joints: Sequence[str] | None = None,
    need: Sequence[str] = ('joint_states', 'reference'),
    want: Sequence[str] = ('command', 'applied'),
    progress: Callable[[int, int], None] | None = None,
) -> Recording:
    """Open a bag and decode the topics of the roles in ``need`` (required) and ``want`` (if present).

    Args:
        path: Bag directory, its ``metadata.yaml`` or an ``.mcap`` file.
        topics: Topic names of the roles (default :class:`TopicNames`).
        joints: Joints to analyse, the links in order; default the reference's
            ``joint_names``, else those of the stored configuration (else, without a
            reference, the JointState joints).
        need: Roles that must be in the bag.
        want: Roles read when present.
        progress: ``progress(done, total)`` in messages while the topics are read.

    Raises:
        NotABagError: ``path`` is not a bag.
        MissingTopicError: A needed topic is missing or empty.
        WrongTypeError: A needed topic has another type.
        AnalysisError: The joints do not fit the topics.
    """
    start = time.perf_counter()
    names = topics or TopicNames()
    bag = open_bag(path)
    roles = ['joint_states', *[r for r in ('reference', 'command', 'applied') if r in need or r in want]]
    resolved: dict[str, str | None] = {}
    for role in roles:
        resolved[role] = _resolve(bag, names, role, required=role in need or role == 'joint_states')
    wanted = list(dict.fromkeys(t for t in resolved.values() if t is not None))
    total = sum(bag.topics[t].message_count for t in wanted)
    done = 0

    def step(n: int) -> None:
        nonlocal done
        done += n
        if progress is not None:
            progress(done, total)

    data = read_topics(bag, wanted, step)
    states = data[resolved['joint_states']]  # type: ignore[index]
    assert isinstance(states, JointSeries)
    reference = data[resolved['reference']] if resolved.get('reference') else None
    config = stored_config(bag)
    nameless = isinstance(reference, JointSeries) and bool(reference.joints) and all(
        _positional(j) for j in reference.joints)
    if nameless:
        labels = list(joints) if joints else config_joint_names(config)
        given_by = '--joint-names' if joints else 'the stored configuration'
        reference = _name_columns(reference, labels, given_by)  # type: ignore[arg-type]
    picked, source = _pick_joints(states, reference, joints, config)  # type: ignore[arg-type]
    if nameless and source == 'reference':
        source = 'config'  # the reference's columns took the configuration's names
    rec = Recording(
        path=Path(path),
        bag=bag,
        config=config,
        joints=picked,
        joints_from=source,
        states=states.select(picked),
        reference=reference.select(picked) if isinstance(reference, JointSeries) else None,
        command=data[resolved['command']] if resolved.get('command') else None,  # type: ignore[arg-type]
        applied=data[resolved['applied']] if resolved.get('applied') else None,  # type: ignore[arg-type]
        topics=resolved,
    )
    rec.load_seconds = time.perf_counter() - start
    return rec
