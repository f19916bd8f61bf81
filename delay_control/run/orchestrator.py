"""One run through the ROS stack: start, connect, start the experiment, stop, drain, close.

The sequence and its rules are in doc/run.md (:meth:`Orchestrator.run`).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import delay_control
from delay_control import failures, realtime, topics
from delay_control.progress import Progress
from delay_control.ros_env import (apply_to_this_process, claim_domain, dds_profile, environ, ros_environ,
                                   user_domain)
from delay_control.run import connect, graph_watch, procs, security, shm
from delay_control.run.errors import NodeFailed, RunError, RunInterrupted, RunSetupError
from delay_control.run.outcome import MachineSnapshot, Outcome, cpu_seconds, machine_between, machine_now
from delay_control.run.plan import (NODES, RunPlan, realtime_asked, realtime_refused, realtime_text,
                                   recorder_realtime, write_params)
from delay_control.run.recorder import NODE_NAME as RECORDER, topic_spec

__all__ = ['Orchestrator', 'Outcome', 'cpu_seconds', 'domain']

#: (SIGINT, SIGTERM) timeouts when stopping processes, s: after a completed run, after a failure.
STOP_TIMEOUTS = (3.0, 2.0)
FAIL_TIMEOUTS = (0.7, 0.3)
_TICK = 0.02
#: Lines of a composed process's log searched for the node that failed.
TAIL_ALL = 10_000


def domain() -> int:
    """The user's ROS_DOMAIN_ID, else a free one claimed for this process."""
    given = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if given:
        try:
            return int(given)
        except ValueError:
            raise RunSetupError(f'ROS_DOMAIN_ID must be an integer, got {given!r}') from None
    return claim_domain()


class _Signals:
    """SIGINT/SIGTERM set a flag while the run is on (the previous handlers come back after)."""

    def __init__(self) -> None:
        self.count = 0
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread: the caller handles signals
                break
        return self

    def _handler(self, signum: int, frame: Any) -> None:  # noqa: ARG002 -- the signature signal.signal calls
        self.count += 1

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Orchestrator:
    """Runs one :class:`RunPlan` (see module doc).

    Args:
        plan: What to run.
        startup_timeout: Longest wait for the processes to come up and connect, s.
        log: Progress lines go here.
        quiet: No live progress of the experiment (the start and stop lines still go to ``log``).

    """

    def __init__(self, plan: RunPlan, *, startup_timeout: float = 60.0,
                 log: Callable[[str], None] | None = None, quiet: bool = False) -> None:
        self.plan = plan
        self.quiet = quiet
        self.startup_timeout = startup_timeout
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.children: list[procs.Child] = []
        self.recorder: procs.Child | None = None
        self.outcome = Outcome()
        self._owner: dict[str, procs.Child] = {}  # node name -> its process
        self._signals = _Signals()
        self.sup: Any = None
        self.watch: graph_watch.GraphWatch | None = None
        self._dds_profile: dict[str, str] = {}  # the run's Fast DDS profile (ros_env.dds_profile)
        #: A node refused a foreign publisher: the loop is safe (zero torque), so the run stops as cleanly as a
        #: completed one (its counts answered, the bag drained), not with a failure's short timeouts.
        self._foreign_stop = False
        self._machine_at_start: MachineSnapshot | None = None  # every process's CPU time as the experiment starts
        #: Fast DDS files the run's processes held once connected: a segment only its owner maps goes too
        self._dds_files: set[str] = set()

    # --- set-up -----------------------------------------------------------------------

    def _topics(self) -> list[dict[str, Any]]:
        lock = self.plan.lockstep
        every = len(self.plan.nodes)  # '*': every node of the run publishes it
        return [topic_spec(t.resolved, t.type, t.record_qos(lock), publishers=every if t.publisher == '*' else 1)
                for t in topics.of_run(lock) if t.resolved not in self.plan.exclude_topics]

    def _prepare(self) -> dict[str, str]:
        plan = self.plan
        if plan.bag.exists() and any(plan.bag.iterdir()):
            raise RunSetupError(f'{plan.bag} exists already: give another --out (a bag is never written over)')
        (plan.out / 'logs').mkdir(parents=True, exist_ok=True)
        write_params(plan)
        spec = {'bag': str(plan.bag), 'compression': 'zstd', 'config': plan.stored_config(), 'topics': self._topics(),
                'realtime': recorder_realtime(plan), 'sim_time': plan.lockstep}
        (plan.out / 'recorder.json').write_text(json.dumps(spec, indent=1, default=str), encoding='utf-8')
        if plan.discovery == 'user':  # a drive on another computer: the user's discovery settings, as they are
            dom, settings = user_domain()
            self.log(f'run: ROS discovery as the environment sets it: {settings}')
        else:
            dom = domain()
        self.outcome.domain_id = dom
        apply_to_this_process(dom, plan.discovery)  # this process's own node (rclpy reads it at init)
        env = ros_environ(dom, discovery=plan.discovery)
        # every process of the run finds a newcomer (an intruder) within ANNOUNCEMENT_PERIOD, and its shared
        # memory holds a recorder held up for seconds (ros_env.dds_profile); this one too (run())
        self._dds_profile = dds_profile(plan.out / 'fastdds_profile.xml')
        env.update(self._dds_profile)
        if plan.security is not None:  # SROS2: every process in its enclave, enforced (run/security.py)
            env.update(security.environ(plan.security))
            os.environ.update(security.environ(plan.security))  # this process's own node too
        # the children import the very delay_control this process runs (a checkout or the install)
        root = str(Path(delay_control.__file__).resolve().parent.parent)
        env['PYTHONPATH'] = os.pathsep.join([root, *filter(None, [env.get('PYTHONPATH')])])
        return env

    def _start_processes(self, env: dict[str, str]) -> None:
        plan = self.plan
        logs = plan.out / 'logs'
        common = ['--ros-args', '--params-file', str(plan.params_file.resolve())]

        def enclave(process: str) -> list[str]:
            return security.ros_args(process) if plan.security is not None else []

        self.recorder = procs.start('recorder', procs.python_module(
            'delay_control.run.recorder', '--spec', str((plan.out / 'recorder.json').resolve()),
            *(['--ros-args', *enclave('recorder')] if plan.security is not None else [])),
            env, logs / 'recorder.log')
        self.children.append(self.recorder)
        self._owner[RECORDER] = self.recorder
        for name, group in plan.groups:
            if len(group) == 1:
                remaps = list(topics.RELAY_REMAPS) if name == 'delay_relay' else []
                argv = procs.python_module(f'delay_control.nodes.{name}', *common, *remaps, *enclave(name))
            else:  # composed: one executor for the group (nodes/compose.py names the node that fails)
                without = [a for n in NODES if n not in group for a in ('--without', n)]
                argv = procs.python_module('delay_control.nodes.compose', *without, *common, *enclave(name))
            child = procs.start(name, argv, env, logs / f'{name}.log')
            self.children.append(child)
            for n in group:
                self._owner[n] = child

    def _write_pids(self) -> None:
        # so that whoever runs us (a test, a user) can find and stop every process of the run
        pids = {c.name: c.pid for c in self.children}
        (self.plan.out / 'pids.json').write_text(json.dumps(pids), encoding='utf-8')

    # --- watching ---------------------------------------------------------------------

    def _check(self) -> None:
        """Raise if a process died, a node aborted, or the user interrupted (and watch the graph)."""
        if self.watch is not None:
            self.watch.poll()
        for child in self.children:
            if not child.alive():
                names = [n for n, c in self._owner.items() if c is child]
                reason = f'process {child.death()} (pid {child.pid})'
                who = child.name
                if len(names) > 1:  # composed: its log names the node whose code raised
                    who = failures.node_in(child.tail(TAIL_ALL)) or who
                    reason = f'{reason}, process {child.name} ({", ".join(names)})'
                raise NodeFailed(who, reason, child.tail())
        if self.sup is not None and self.sup.aborts:
            node, message = self.sup.aborts[0]
            if self.watch is not None:
                self.watch.poll(force=True)  # an abort may be an intruder's doing: name it now, before it leaves
                if 'foreign publisher' in message:
                    self._foreign_stop = True
                    self.watch.witness(self.sup.spin)
            child = self._owner.get(node)
            raise NodeFailed(node, f'aborted the run: {message}', child.tail() if child else '')
        if self._signals.count:
            raise RunInterrupted

    def _wait_connected(self) -> None:
        t0 = time.monotonic()
        missing: list[str] = ['nothing checked yet']
        while True:
            self._check()
            missing = connect.missing(self.sup, self.plan, {n: c.alive for n, c in self._owner.items()},
                                      self.outcome.domain_id)
            if not missing:
                self.outcome.connect_s = time.monotonic() - t0
                return
            if time.monotonic() - t0 > self.startup_timeout:
                break
            self.sup.spin(0.05)
        # name the node: the first one missing from the graph, else the first one named
        blame = next((m.split()[1] for m in missing if m.startswith('node ')), None)
        child = self._owner.get(blame) if blame else None
        raise NodeFailed(blame, f'not up and connected after {self.startup_timeout:g} s: ' + '; '.join(missing),
                         child.tail() if child else '')

    def _find_state_source(self) -> None:
        """``--plant external`` without ``--state-source``: the one node publishing joint_states is the drive's.

        Found once, now (the drive is up and matched), and set as the controller's ``state_source``: from
        then on a second publisher there is foreign.
        """
        topic = topics.JOINT_STATES.resolved
        end = time.monotonic() + 5.0
        while True:
            eps = self.sup.publishers(topic)
            if eps and all(ep.known for ep in eps) or time.monotonic() > end:
                break
            self.sup.spin(0.05)
        nodes = sorted({ep.node for ep in eps})
        if len(nodes) != 1:
            raise NodeFailed('predictor_controller', f'{topic} has {len(nodes)} publishing nodes '
                             f'({", ".join(map(str, eps)) or "none"}): the drive\'s cannot be told; name it with '
                             '--state-source NODE (or --state-source "" to take any)')
        problem = self.sup.set_string('predictor_controller', 'state_source', nodes[0], 5.0)
        if problem is not None:
            raise NodeFailed('predictor_controller', f'state_source not set to {nodes[0]}: {problem}')
        self.watch.expect(topic, nodes[0])
        self.outcome.state_source = nodes[0]
        self.log(f'run: {topic} comes from {nodes[0]} (found at start): the controller takes it from no other')

    # --- the experiment ---------------------------------------------------------------

    def _start_nodes(self) -> None:
        order = list(self.plan.nodes)
        if self.plan.lockstep:
            order = ['trajectory_generator', 'predictor_controller', 'delay_relay', 'plant_sim']
        for n in order:
            reply = self.sup.call(f'/{n}/start', 5.0, self._owner[n].alive)
            self._check()
            if reply is None or not reply.get('success'):
                raise NodeFailed(n, f'refused or did not answer /{n}/start: {reply}', self._owner[n].tail())

    def _progress_fields(self) -> dict[str, Any]:
        """Missed deadlines (all nodes), the VM's steal so far and the controller's running RMS."""
        fields: dict[str, Any] = {}
        missed = 0
        for st in self.sup.status.values():
            try:
                missed += int(float(st.value('missed_deadlines') or 0))
            except ValueError:
                pass
        if not self.plan.lockstep:
            fields['missed'] = missed
            fields['steal'] = '-'  # a slow spell of the VM shows as it happens
            if (a := self._machine_at_start) is not None:
                span, steal = time.monotonic() - a.t, realtime.steal_ms() - a.steal_ms
                if span > 0.5 and math.isfinite(steal):
                    fields['steal'] = f'{steal * 1e-3 / (span * (os.cpu_count() or 1)):.0%}'
        ctrl = self.sup.status.get('predictor_controller')
        rms = ctrl.value('tracking_rms_deg') if ctrl is not None else ''
        if rms:
            fields['RMS'] = ' / '.join(rms.split()) + ' deg'
        return fields

    def _wait_done(self, t_start: float) -> None:
        with Progress('run', self.plan.steps if self.plan.lockstep else self.plan.duration,
                      'steps' if self.plan.lockstep else 's', quiet=self.quiet) as progress:
            self._wait_done_showing(t_start, progress)

    def _wait_done_showing(self, t_start: float, progress: Progress) -> None:
        plan = self.plan
        last_sample, last_change = '', time.monotonic()
        stall = max(10.0, 3.0 * float(plan.config['plant_sim']['diagnostics_period']))
        while True:
            self._check()
            now = time.monotonic()
            if not plan.lockstep:
                if now - t_start >= plan.duration:
                    return
                progress.set(now - t_start, **self._progress_fields())
                self.sup.spin(min(_TICK, plan.duration - (now - t_start)))
                continue
            st = self.sup.status.get('plant_sim')
            if st is not None and st.value('finished') == 'True':
                return
            sample = st.value('sample') if st is not None else ''
            try:
                progress.set(int(sample or 0), **self._progress_fields())
            except ValueError:
                pass
            if sample != last_sample:
                last_sample, last_change = sample, now
            elif now - last_change > stall:
                raise NodeFailed(None, f'the lockstep loop stalled: no progress for {stall:g} s '
                                       f'(plant_sim at sample {sample or 0} of {plan.steps})')
            self.sup.spin(_TICK)

    # --- shutting down ----------------------------------------------------------------

    def _stop_nodes(self, failed: bool) -> None:
        out = self.outcome
        now, start = machine_now(), self._machine_at_start  # every process's CPU time just before the stop
        if start is not None:
            out.machine = machine_between(start, now, {os.getpid(), *(c.pid for c in self.children)})
        for child in self.children:
            cpu = now.processes.get(child.pid) if child.alive() else None
            if cpu is not None:
                out.cpu_s[child.name] = cpu
                if start is not None and child.pid in start.processes:
                    out.cpu_run_s[child.name] = cpu - start.processes[child.pid]
        published: dict[str, int] = {}
        order = list(reversed(self.plan.nodes)) if not self.plan.lockstep else list(self.plan.nodes)
        for n in order:
            child = self._owner[n]
            if not child.alive():
                continue
            reply = self.sup.call(f'/{n}/stop', 1.0 if failed else 5.0, child.alive)
            if reply is None:
                continue
            out.node_reports[n] = reply
            for topic, count in reply.get('published', {}).items():
                published[topic] = published.get(topic, 0) + int(count)
        out.published = published
        out.diagnostics = {n: dict(s.values, level=str(s.level), message=s.message) for n, s in self.sup.status.items()}
        self._realtime_outcome()

    def _realtime_outcome(self) -> None:
        """The final record of what each process asked for and got: the one made at start-up, else made now."""
        if not self.outcome.realtime:
            self._query_realtime(timeout=0.5)

    def _query_realtime(self, timeout: float) -> dict[str, dict[str, Any]]:
        """Ask every process's ``~/status`` what it got (it applies its settings once, at start) and record it.

        ``outcome.realtime``: ``{process: {"asked", "applied"}}``, ``applied`` as
        :func:`delay_control.nodes.scheduling.granted` replies (``None``: no answer).
        """
        out = self.outcome
        for n, want in realtime_asked(self.plan, RECORDER).items():
            child = self._owner.get(n)
            reply = (self.sup.call(f'/{n}/status', timeout, child.alive)
                     if self.sup is not None and child is not None and child.alive() else None)
            out.realtime[n] = {'asked': want, 'applied': (reply or {}).get('realtime')}
        return out.realtime

    def _drain(self, failed: bool) -> None:
        """Wait until the recorder holds every message the nodes said they published."""
        out = self.outcome
        rec = self.recorder
        if rec is None or not rec.alive():
            out.recorder_ok = False
            return
        end = time.monotonic() + (1.0 if failed else 5.0)
        while True:
            reply = self.sup.call(f'/{RECORDER}/status', max(0.1, end - time.monotonic()), rec.alive)
            if reply is not None:
                out.recorded = {k: int(v) for k, v in reply.get('counts', {}).items()}
                if all(out.recorded.get(t, 0) >= n for t, n in out.published.items()
                       if t not in self.plan.exclude_topics):
                    return
            if time.monotonic() > end or not rec.alive():
                return
            self.sup.spin(0.05)

    def _shutdown(self) -> None:
        # a failed run ends at once (short timeouts); a completed or interrupted one cleanly,
        # unless the user presses Ctrl-C again
        failed = (self.outcome.status == 'failed' and not self._foreign_stop) or self._signals.count > 1
        # Fast DDS files of the run (this process maps its children's too: those of one dead already)
        dds_files = self._dds_files | self._held_dds_files()
        if self.sup is not None:
            try:
                if self.watch is not None:
                    self.watch.settle(self.sup.spin)
                    self.watch.stop_counting()
                self._stop_nodes(failed)
                self._drain(failed)
            except Exception as err:  # noqa: BLE001 - whatever happens, the processes are stopped below
                self.log(f'while stopping: {type(err).__name__}: {err}')
        procs.stop(self.children, FAIL_TIMEOUTS if failed else STOP_TIMEOUTS)
        out = self.outcome
        out.stop_s = (time.time_ns() - out.ended_ns) / 1e9
        out.stopped_by = {c.name: c.how_stopped or c.death() for c in self.children}
        rec = self.recorder
        if rec is not None and rec.proc.returncode != 0:
            out.recorder_ok = False
            if out.status == 'completed':  # the bag may not be complete: not a completed run
                out.status = 'failed'
                out.error = NodeFailed('recorder', f'{rec.death()} while closing the bag', rec.tail())
        if self.watch is not None:
            out.foreign = list(self.watch.found)
            out.foreign_counts = self.watch.counts(out.published)
            self._publishers_into_bag(out.foreign)
        if self.sup is not None:
            self.sup.close()
            self.sup = None
        out.shm_removed = len(shm.remove_dead(dds_files))  # what killed children left in /dev/shm

    def _held_dds_files(self) -> set[str]:
        return shm.held_by([os.getpid(), *(c.pid for c in self.children if c.alive())])

    def _publishers_into_bag(self, found: list[dict[str, Any]]) -> None:
        """The bag's record of publishers (metadata.yaml) judged as the run expected, with what the watch found."""
        from delay_control import sources  # noqa: PLC0415 -- only when there is something to add
        from delay_control.bag.storage.metadata import read_metadata_file, write_metadata_file  # noqa: PLC0415 -- only when it runs

        try:
            info = read_metadata_file(self.plan.bag)
            if info is None:
                return
            custom = info.setdefault('custom_data', {}) or {}
            info['custom_data'] = custom
            expected = {t: c.source for t, c in self.watch.checks.items()} if self.watch is not None else {}
            custom[sources.PUBLISHERS_KEY] = sources.merged_record(custom.get(sources.PUBLISHERS_KEY), found, expected)
            write_metadata_file(self.plan.bag, info)
        except Exception as err:  # noqa: BLE001 - the summary still names them
            self.log(f'run: the publishers could not be judged in the bag\'s metadata: {err}')

    # --- the whole run ------------------------------------------------------------------

    def run(self) -> Outcome:
        """Run the plan; the outcome says how it went (processes are always stopped)."""
        from delay_control.run.supervisor import Supervisor  # noqa: PLC0415 -- rclpy: only when a run starts

        plan = self.plan
        out = self.outcome
        env = self._prepare()
        t_start = time.monotonic()
        with self._signals:
            try:
                with environ(self._dds_profile):  # read as the participant is made: not left for later ones
                    self.sup = Supervisor(security.ros_args(security.ORCHESTRATOR) if plan.security is not None else ())
                expected = graph_watch.expected(plan.config, plan.lockstep)
                if plan.find_state_source:  # judged once found (_find_state_source)
                    expected.pop(topics.JOINT_STATES.resolved, None)
                self.watch = graph_watch.GraphWatch(self.sup, expected, self.log)
                self.log(f'run: {plan.clock} clock, plant {plan.plant}, '
                         f'processes: {plan.describe_processes()}; ROS domain '
                         f'{out.domain_id}; logs in {plan.out / "logs"}')
                try:
                    self._start_processes(env)
                finally:
                    self._write_pids()
                self._wait_connected()
                if plan.find_state_source:
                    self._find_state_source()
                granted = self._query_realtime(timeout=2.0)
                self.log(f'run: real time granted: {realtime_text(granted)}')
                refused = realtime_refused(granted)
                if refused:  # one warning for the run, not one per process
                    self.log('run: WARNING: ' + realtime.refusal_warning(
                        [f'real time refused to {", ".join(refused)} (they run on without it)']))
                what = f'{plan.steps} lockstep steps' if plan.lockstep else f'{plan.duration:g} s on the wall clock'
                self.log(f'run: connected after {out.connect_s:.2f} s; starting {what}')
                self._dds_files = self._held_dds_files()
                self._start_nodes()
                t_start = time.monotonic()
                self.watch.started()
                self._machine_at_start = machine_now()
                self._wait_done(t_start)
                out.run_s = time.monotonic() - t_start
                out.status = 'completed'
            except RunInterrupted as err:
                out.status, out.error = 'interrupted', err
                out.run_s = time.monotonic() - t_start
            except RunError as err:
                out.status, out.error = 'failed', err
                out.run_s = time.monotonic() - t_start
            finally:
                out.ended_ns = time.time_ns()
                self._shutdown()
        return out
