"""What a stored configuration says about a run: controller, delays, rate, clock.

The stored configuration holds only the values the run's parameter files set; the nodes ran with the schema's
defaults for the rest (:func:`delay_control.params.merged`), and so do these readings.  ``tau_hat`` is
``assumed_delay + loop_delay`` in wall-clock runs, as the controller computes it, and ``assumed_delay`` alone
in lockstep, whose loop adds no delay (:func:`delay_control.params.experiment`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from delay_control import params
from delay_control.core.controllers import ControllerSpec

from .recording import config_rate_hz



@dataclass(frozen=True)
class Configured:
    """Settings of a run from its stored configuration (``None``: not stored).

    Attributes:
        controller: Control law name.
        delay_s: The relay's injected delay (``delay_relay.delay``).
        delay_model: ``delay_relay.delay_model``.
        jitter_s: ``delay_relay.jitter``.
        assumed_delay_s: ``predictor_controller.assumed_delay``.
        loop_delay_s: ``predictor_controller.loop_delay``.
        tau_hat_s: What the predictor assumed (see module doc).
        rate_hz: Loop rate.
        clock: ``wall`` or ``lockstep``.
        trigger: The controller's ``trigger`` (``timer`` or ``joint_states``).
        label: ``experiment.label``.
    """

    controller: str | None = None
    delay_s: float | None = None
    delay_model: str | None = None
    jitter_s: float | None = None
    assumed_delay_s: float | None = None
    loop_delay_s: float | None = None
    tau_hat_s: float | None = None
    rate_hz: float | None = None
    clock: str | None = None
    trigger: str | None = None
    label: str = ''

    @property
    def lockstep(self) -> bool:
        """Whether the run stepped in lockstep (by ``experiment.clock`` or the controller's trigger)."""
        return self.clock == 'lockstep' or self.trigger == 'joint_states'

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form, delays in ms."""
        def ms(v: float | None) -> float | None:
            return None if v is None else v * 1e3

        return {'controller': self.controller, 'delay_ms': ms(self.delay_s), 'delay_model': self.delay_model,
                'jitter_ms': ms(self.jitter_s), 'assumed_delay_ms': ms(self.assumed_delay_s),
                'loop_delay_ms': ms(self.loop_delay_s), 'tau_hat_ms': ms(self.tau_hat_s), 'rate_hz': self.rate_hz,
                'clock': self.clock, 'trigger': self.trigger, 'label': self.label}


def section(config: Mapping[str, Any] | None, node: str) -> dict[str, Any]:
    """``node``'s values in a stored configuration, with the shared (``/**``, ``/**/node``, ...) ones rcl gives it."""
    return params.config_values(config, node)


def _merged(config: Mapping[str, Any], node: str) -> dict[str, Any]:
    return params.merged(node, section(config, node))


def configured(config: Mapping[str, Any] | None) -> Configured:
    """Read the run's settings from a stored configuration (all ``None`` without one)."""
    if not isinstance(config, Mapping):
        return Configured()
    try:
        return _configured(config)
    except (TypeError, ValueError, KeyError):
        # a configuration of another version or tool: report the run without it
        return Configured(label='(stored configuration not understood)')


def _configured(config: Mapping[str, Any]) -> Configured:
    ctrl = _merged(config, 'predictor_controller')
    relay = _merged(config, 'delay_relay')
    exp = _merged(config, 'experiment')
    clock = str(exp['clock'])
    trigger = str(ctrl['trigger'])
    lockstep = clock == 'lockstep' or trigger == 'joint_states'
    assumed, loop = float(ctrl['assumed_delay']), float(ctrl['loop_delay'])
    return Configured(
        controller=str(ctrl['controller']),
        delay_s=float(relay['delay']),
        delay_model=str(relay['delay_model']),
        jitter_s=float(relay['jitter']),
        assumed_delay_s=assumed,
        loop_delay_s=loop,
        tau_hat_s=assumed if lockstep else assumed + loop,
        rate_hz=config_rate_hz(config) or float(ctrl['rate_hz']),
        clock=clock,
        trigger=trigger,
        label=str(section(config, 'experiment').get('label', '') or ''),
    )


def controller_spec(values: Mapping[str, Any], *, lockstep: bool) -> ControllerSpec:
    """The core controller the node ran with (``tau_hat`` by the rule of the module doc)."""
    return params.controller_spec(values, include_loop_delay=not lockstep)
