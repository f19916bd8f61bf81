"""The Foxglove and PlotJuggler layouts shipped in ``share/delay_control/layouts``, and their check against a bag.

:func:`check` lists every topic and field a layout names that a bag lacks, by each tool's naming rule
(Foxglove message paths, PlotJuggler series names).  The rules: ``doc/tools.md``.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from delay_control.core.errors import DelayControlError

PACKAGE = 'delay_control'
FILES = {'foxglove': 'delay_control.foxglove.json', 'plotjuggler': 'delay_control.plotjuggler.xml'}
_STEP = re.compile(r'\.([A-Za-z_]\w*)|\[(\d+)\]')
_PJ_STEP = re.compile(r'^([A-Za-z_]\w*)((?:\[\d+\])*)$')


class LayoutError(DelayControlError):
    """A layout does not fit a bag, or cannot be found."""


def layout_dir() -> Path:
    """The checkout's ``layouts/``, else the installed ``share/delay_control/layouts``."""
    from delay_control.configs import share_dir  # noqa: PLC0415 - configs reads YAML: only when asked

    return share_dir('layouts')


def layout_path(tool: str) -> Path:
    """The layout file of ``tool`` (``foxglove`` or ``plotjuggler``)."""
    if tool not in FILES:
        raise LayoutError(f'no layout for {tool!r}; there are: {", ".join(FILES)}')
    return layout_dir() / FILES[tool]


def foxglove_names(path: Path) -> list[str]:
    """Every message path and topic the Foxglove layout reads (user-script outputs excluded, inputs included)."""
    doc = json.loads(path.read_text(encoding='utf-8'))
    outputs, names = set(), []
    for node in doc.get('userNodes', {}).values():
        code = node['sourceCode']
        outputs.update(re.findall(r'export const output = "([^"]+)"', code))
        for inputs in re.findall(r'export const inputs = \[([^\]]*)\]', code):
            names += re.findall(r'"([^"]+)"', inputs)
    for panel in doc['configById'].values():
        names += [p['value'] for p in panel.get('paths', [])]
        if 'topicToRender' in panel:
            names.append(panel['topicToRender'])
    return [n for n in names if n.split('.', 1)[0] not in outputs]


def foxglove_statuses(path: Path) -> list[tuple[str, str, str]]:
    """The diagnostics statuses the Foxglove layout's panels select: ``(topic, hardware_id, name)``."""
    doc = json.loads(path.read_text(encoding='utf-8'))
    return [(p['topicToRender'], p.get('selectedHardwareId', ''), p['selectedName'])
            for p in doc['configById'].values() if 'topicToRender' in p and p.get('selectedName')]


def plotjuggler_names(path: Path) -> list[str]:
    """Every series the PlotJuggler layout plots or its custom series read (custom series excluded)."""
    root = ET.parse(path).getroot()
    custom = {s.get('name') for s in root.iter('snippet')}
    names = [c.get('name', '') for c in root.iter('curve')]
    for snippet in root.iter('snippet'):
        linked, extra = snippet.find('linked_source'), snippet.find('additional_sources')
        sources = ([linked] if linked is not None else []) + list(extra if extra is not None else [])
        names += [e.text or '' for e in sources]
    return [n for n in names if n not in custom]


def _walk(msg: Any, steps: list[tuple[str, str]]) -> bool:
    for field, index in steps:
        if field:
            if not hasattr(msg, field):
                return False
            msg = getattr(msg, field)
        else:
            i = int(index)
            if i >= len(msg):
                return False
            msg = msg[i]
    return True


#: Messages of a topic looked at: a lockstep relay's first outputs are empty placeholders.
SAMPLE = 2000


def _samples(bag: Any) -> dict[str, list[Any]]:
    # the first SAMPLE messages of each topic, and every DiagnosticArray (one status per node and message)
    out: dict[str, list[Any]] = {}
    for topic, info in bag.topics.items():
        every = info.msgtype == 'diagnostic_msgs/msg/DiagnosticArray'
        for _, _, _, msg in bag.messages(topic):
            out.setdefault(topic, []).append(msg)
            if not every and len(out[topic]) >= SAMPLE:
                break
    return out


def _foxglove_ok(name: str, samples: dict[str, list[Any]]) -> bool:
    topic, _, rest = name.partition('.')
    if topic not in samples:
        return False
    steps = [(m.group(1) or '', m.group(2) or '') for m in _STEP.finditer('.' + rest)] if rest else []
    return any(_walk(msg, steps) for msg in samples[topic])


def _plotjuggler_ok(name: str, samples: dict[str, list[Any]], types: dict[str, str]) -> bool:
    topic = max((t for t in samples if name.startswith(t + '/')), key=len, default=None)
    if topic is None:
        return False
    rest = name[len(topic) + 1:]
    if types[topic] == 'sensor_msgs/msg/JointState':
        joint, _, field = rest.rpartition('/')
        return field in ('position', 'velocity', 'effort') and any(
            joint in list(m.name) and len(getattr(m, field)) == len(m.name) for m in samples[topic])
    if types[topic] == 'diagnostic_msgs/msg/DiagnosticArray':
        for msg in samples[topic]:
            for st in msg.status:
                # the status itself is the level series; each value a series below it
                prefix = f'{st.hardware_id}/{st.name}' if st.hardware_id else st.name
                if rest == prefix or (rest.startswith(prefix + '/') and rest[len(prefix) + 1:] in
                                      {kv.key for kv in st.values}):
                    return True
        return False
    steps: list[tuple[str, str]] = []
    for part in rest.split('/'):
        m = _PJ_STEP.match(part)
        if m is None:
            return False
        steps.append((m.group(1), ''))
        steps += [('', i) for i in re.findall(r'\[(\d+)\]', m.group(2))]
    return any(_walk(msg, steps) for msg in samples[topic])


def check(tool: str, bag_path: str | Path, layout: Path | None = None) -> list[str]:
    """The names ``tool``'s layout reads that ``bag_path`` does not hold (empty: the layout fits)."""
    from delay_control.bag import open_bag  # noqa: PLC0415 -- bag reading is the optional 'bag' extra

    path = layout or layout_path(tool)
    if not path.is_file():
        raise LayoutError(f'the {tool} layout {path} is not installed')
    bag = open_bag(bag_path)
    samples = _samples(bag)
    if tool == 'foxglove':
        missing = [n for n in foxglove_names(path) if not _foxglove_ok(n, samples)]
        for topic, hw, name in foxglove_statuses(path):
            if not any(st.name == name and st.hardware_id == hw for msg in samples.get(topic, []) for st in msg.status):
                missing.append(f'{topic}: status {name!r} of hardware_id {hw!r}')
        return missing
    types = {t: i.msgtype for t, i in bag.topics.items()}
    return [n for n in plotjuggler_names(path) if not _plotjuggler_ok(n, samples, types)]
