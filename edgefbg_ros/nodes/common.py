"""Node plumbing shared by the nodes: QoS, validated parameters, the entry point.

QoS profiles are exactly docs/design.md §3: every publisher offers reliable (a best-effort
publisher would starve reliable subscribers such as a recorder); only consumers of
``/fbg/spectra`` may choose best effort (REP 2003, docs/ros2_ml_ecosystem.md §0.4 and §1.7).

Parameters are dataclass fields (:func:`edgefbg_ros.params.doc` gives each its description
and range); :func:`declare_config` declares them, typed as the field and with the range in the
descriptor, converts strictly (``max_batch:=abc`` is an error naming ``max_batch``, not
``int('abc')``) and :func:`~edgefbg_ros.params.check_fields` enforces the ranges, so a bad value
stops the node at start with one line instead of a spinning timer or an ``RCLError`` later.
At run time (``ros2 param set``) a field marked ``live`` takes effect at once through the
node's ``apply`` hook, or is refused with the same line; every other parameter is read-only.

:class:`ManagedNode` makes a node a lifecycle node (docs/design.md §3, "Lifecycle and
services") that, with ``autostart``, configures and activates itself at construction, so a
refused configure still ends ``ros2 run`` with exit 2 and one line (:func:`run_node`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import sys
import threading
import typing
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import rclpy
from lifecycle_msgs.msg import State
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from edgefbg_ros.errors import EdgefbgError, ParameterError
from edgefbg_ros.params import rule_text

PACKAGE = 'edgefbg_ros'
SOURCE_ROOT = Path(__file__).resolve().parents[2]

SPECTRA_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
"""``/fbg/spectra`` as the driver offers it: reliable, keep last 10."""
SPECTRA_SUB_QOS = qos_profile_sensor_data
"""``/fbg/spectra`` as the inference node takes it by default: best effort, keep last 5."""
WAVELENGTHS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""``/fbg/wavelengths``: reliable, transient local, depth 1 (latched; published once)."""
SHAPE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""``/fbg/shape``, ``/fbg/path`` and ``/mocap/markers``: reliable, keep last 10."""
DIAGNOSTICS_QOS = QoSProfile(depth=10)
"""``/diagnostics``: the default profile."""
REFUSALS = (EdgefbgError, ValueError, TimeoutError)
"""What refuses a change at run time (a parameter set, a service call) with its one line: bad
input, or the batching worker not between calls in time (a hung model call)."""


def find_share_file(relative: str) -> Path:
    """A file of the package: the installed share directory first, then the source tree.

    ``get_package_share_directory`` needs ``AMENT_PREFIX_PATH`` (colcon sets it; the Makefile
    and test/conftest.py point it at the venv; unset, it raises OSError). The source-tree
    fallback serves a plain checkout. Returns the share path (even if missing) when neither
    has the file.
    """
    candidates = []
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
        try:
            candidates.append(Path(get_package_share_directory(PACKAGE)) / relative)
        except (PackageNotFoundError, OSError):
            pass
    except ImportError:
        pass
    candidates.append(SOURCE_ROOT / relative)
    for path in candidates:
        if path.exists():
            return path
    return candidates[0]


def _convert(name: str, default, value, item: type = str):
    """``value`` as the type of ``default``; an int is accepted for a float, nothing else.

    A list (``default`` a list) takes a list of ``item`` values, each converted so.
    """
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        want = 'true or false'
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        want = 'an integer'
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool) \
                and math.isfinite(value):
            return float(value)
        want = 'a finite number'
    elif isinstance(default, str):
        if isinstance(value, (str, int, float)):
            return str(value)
        want = 'a string'
    elif isinstance(default, list):
        if value is None:           # ``topics:=[]``: rcl cannot type an empty list (NOT_SET)
            return []
        if isinstance(value, Iterable) and not isinstance(value, (str, bytes)):
            return [_convert(name, item(), v) for v in value]
        want = 'a list'
    else:
        return value
    raise ParameterError(f"parameter '{name}' must be {want}, got {value!r}")


_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
          float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING}
_ARRAY_TYPES = {bool: Parameter.Type.BOOL_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
                float: Parameter.Type.DOUBLE_ARRAY, str: Parameter.Type.STRING_ARRAY}
_INT64 = (-2 ** 63, 2 ** 63 - 1)


class _Field:
    """One field of a configuration as a ROS parameter: name, default, type and descriptor."""

    def __init__(self, cls, f: dataclasses.Field, prefix: str) -> None:
        self.field = f.name
        self.name = prefix + f.name
        self.default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        self.live = bool(f.metadata.get('live'))
        self.item = str
        if isinstance(self.default, list):
            args = typing.get_args(typing.get_type_hints(cls)[f.name])
            self.item = args[0] if args else str
            self.type = _ARRAY_TYPES[self.item]
        else:
            self.type = _TYPES[type(self.default)]
        self.meta = f.metadata

    def convert(self, value):
        """``value`` as this field's type (:class:`ParameterError` naming it otherwise)."""
        return _convert(self.name, self.default, value, self.item)

    def parameter(self, value) -> Parameter:
        """A ROS parameter of this field's type holding ``value`` (already converted)."""
        return Parameter(self.name, self.type, value)

    def descriptor(self) -> ParameterDescriptor:
        """The parameter's descriptor: typed, ruled, with a range; read-only unless live.

        A ROS range is inclusive (and has a step, 0 here: any value). An exclusive bound
        (``gt``/``lt``) cannot be expressed: a float field's range ends at the bound itself, which
        :func:`~edgefbg_ros.params.check_fields` still refuses (at start and at run time, both
        before ROS's own range check); an integer field's ends at the next integer, exactly.
        ``additional_constraints`` states the rule as the description does (``> 0.0``).
        """
        d = ParameterDescriptor(description=self.meta.get('doc', ''), type=self.type.value,
                                read_only=not self.live,
                                additional_constraints=rule_text(self.meta))
        low = next((self.meta[k] for k in ('gt', 'ge') if k in self.meta), None)
        high = next((self.meta[k] for k in ('lt', 'le') if k in self.meta), None)
        if low is None and high is None:
            return d
        if self.type == Parameter.Type.INTEGER:
            d.integer_range = [IntegerRange(
                from_value=_INT64[0] if low is None else int(low) + ('gt' in self.meta),
                to_value=_INT64[1] if high is None else int(high) - ('lt' in self.meta),
                step=1)]
        elif self.type == Parameter.Type.DOUBLE:
            d.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if low is None else float(low),
                to_value=math.inf if high is None else float(high), step=0.0)]
        return d


def declare_config(node, cls, prefix: str = '', apply: Callable[[object], None] | None = None,
                   check: Callable[[object], None] | None = None):
    """Declare one ROS parameter per field of the dataclass ``cls``; return the filled config.

    Each parameter is statically typed as its field's default (a list field as its annotation,
    ``list[str]``: a string array), with the field's rule in its descriptor
    (:meth:`_Field.descriptor`: ``floating_point_range`` / ``integer_range``,
    ``additional_constraints``). At start an int given where a float is expected
    (``rate_hz: 200`` in YAML) is accepted and converted, so parameter files need not write
    ``200.0``; a value of another type raises :class:`ParameterError` naming the parameter;
    ranges are checked by the dataclass (``__post_init__`` calling
    :func:`edgefbg_ros.params.check_fields`).

    At run time (``ros2 param set``, the parameter services) a field whose :func:`~edgefbg_ros.
    params.doc` says ``live=True`` may change: the new values are converted the same way
    (``smoothing_ms 30`` is 30.0) and the dataclass is rebuilt from the current one
    (:func:`dataclasses.replace`, so ``check_fields`` and the cross-field rules run); a refusal
    is ``SetParametersResult(successful=False)`` whose reason is the line the node would print
    at start with that value. A change that is taken is handed to ``apply(new_config)`` once
    ROS has stored it (the node gives the values to the parts that use them).
    ``check(new_config)``, if given, runs before that, once the configuration itself is valid:
    raising one of :data:`REFUSALS` refuses the change with its message as the reason (the
    inference node loads, checks and swaps in a new ``model_path`` there: the one change whose
    taking can fail). Every other field is ``read_only`` (a change needs a restart): ROS
    refuses it. A class with live fields needs ``apply``; one node declares one configuration
    with live fields.
    """
    fields = [_Field(cls, f, prefix) for f in dataclasses.fields(cls)]
    values = {}
    for p in fields:
        node.declare_parameter(p.name, p.default, ParameterDescriptor(
            description=p.meta.get('doc', ''), dynamic_typing=True))
        values[p.field] = p.convert(node.get_parameter(p.name).value)
    config = cls(**values)
    for p in fields:
        node.set_descriptor(p.name, p.descriptor(),
                            p.parameter(getattr(config, p.field)).get_parameter_value())
    live = {p.name: p for p in fields if p.live}
    if live and apply is None:
        raise TypeError(f'declare_config: {cls.__name__} has live fields '
                        f'({", ".join(live)}); pass apply')
    if live:
        _LiveConfig(node, config, live, apply, check)
    return config


class _LiveConfig:
    """The run-time side of :func:`declare_config`: checks, then applies, live changes.

    rclpy checks a parameter's type, range and ``read_only`` before any ``on_set`` callback, in
    its own words. So the pre-set callback (:meth:`convert`, run first) converts the values of
    live fields and checks the rebuilt configuration; a refused change is swapped for the current
    values, which pass rclpy's checks, and :meth:`check` (on set) refuses that very list with the
    configuration's reason, or with the reason ``prepare`` (the node's ``check``) raises.
    :meth:`take` (post set) hands the new configuration to ``apply``. A read-only parameter is
    left to rclpy (``Trying to set a read-only parameter: NAME.``).
    """

    def __init__(self, node, config, live: dict[str, _Field], apply: Callable,
                 prepare: Callable | None = None) -> None:
        if getattr(node, '_edgefbg_live_config', None) is not None:
            raise RuntimeError('declare_config: one configuration with live fields per node')
        node._edgefbg_live_config = self
        self.node, self.config, self.live, self.apply = node, config, live, apply
        self.prepare = prepare
        self._refused = threading.local()
        self._lock = threading.Lock()
        node.add_pre_set_parameters_callback(self.convert)
        node.add_on_set_parameters_callback(self.check)
        node.add_post_set_parameters_callback(self.take)

    def _rebuilt(self, params: list[Parameter]):
        """The configuration with the live values of ``params`` (None when there are none)."""
        changes = {self.live[p.name].field: self.live[p.name].convert(p.value)
                   for p in params if p.name in self.live}
        return dataclasses.replace(self.config, **changes) if changes else None

    def convert(self, params: list[Parameter]) -> list[Parameter]:
        self._refused.params = None
        try:
            self._rebuilt(params)
        except (EdgefbgError, ValueError) as exc:
            stand_ins = [self.node.get_parameter(p.name) if p.name in self.live else p
                         for p in params]
            stand_ins = [Parameter(p.name, p.type_, p.value) for p in stand_ins]
            self._refused.params, self._refused.reason = stand_ins, _one_line(exc)
            return stand_ins
        return [self.live[p.name].parameter(self.live[p.name].convert(p.value))
                if p.name in self.live else p for p in params]

    def check(self, params: list[Parameter]) -> SetParametersResult:
        refused, self._refused.params = getattr(self._refused, 'params', None), None
        if refused is not None and len(refused) == len(params) \
                and all(a is b for a, b in zip(refused, params)):
            return SetParametersResult(successful=False, reason=self._refused.reason)
        try:
            config = self._rebuilt(params)
            if config is not None and self.prepare is not None:
                self.prepare(config)
        except REFUSALS as exc:
            return SetParametersResult(successful=False, reason=_one_line(exc))
        return SetParametersResult(successful=True)

    def take(self, params: list[Parameter]) -> None:
        with self._lock:
            config = self._rebuilt(params)
            if config is None:
                return
            self.apply(config)
            old, self.config = self.config, config
        pairs = ((p.name, getattr(old, p.field), getattr(config, p.field))
                 for p in self.live.values())
        changed = [f'{name} {a!r} -> {b!r}' for name, a, b in pairs if a != b]
        if changed:
            self.node.get_logger().info(f"parameters set: {', '.join(changed)}")


def take_pending(sub, limit: int) -> Iterator:
    """Messages already waiting in ``sub``'s reader, at most ``limit``, without executor rounds.

    rclpy's executor costs a wait-set rebuild and a coroutine per message; after a stall (GIL,
    scheduling) that overhead alone can outlast a 5-deep best-effort reader queue at 1 kHz.
    This takes what is pending with the call the executor itself uses
    (``handle.take_message``), so a backlog is handled at once.
    """
    for _ in range(limit):
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
        if taken is None:
            return
        yield taken[0]


_SUCCESS = TransitionCallbackReturn.SUCCESS
STATE_LABELS = {State.PRIMARY_STATE_UNCONFIGURED: 'unconfigured',
                State.PRIMARY_STATE_INACTIVE: 'inactive', State.PRIMARY_STATE_ACTIVE: 'active',
                State.PRIMARY_STATE_FINALIZED: 'finalized'}
"""The primary lifecycle states by id, labelled as ``~/get_state`` labels them."""


class ManagedNode(LifecycleNode):
    """A lifecycle node whose parts come and go with its states (docs/design.md §3).

    A subclass implements four steps with what only it knows: ``_configure`` (build the
    parts: load the model, make the backend, create the publishers; raise to refuse),
    ``_activate`` (start serving), ``_deactivate`` (stop serving, keeping the parts) and
    ``_release`` (undo ``_configure`` and any activation; it must cope with a partial
    configure). This class maps the transitions onto them: a configure or activate that raises
    is refused (back to unconfigured), its one line logged and kept in :attr:`refusal`;
    shutdown from any state releases; the lifecycle publishers open with activate and close
    with deactivate.

    :meth:`bring_up` is what the ``autostart`` parameter does at construction: configure and
    activate now, raising the refusal itself, so that ``ros2 run`` ends with exit 2 and that
    line (:func:`run_node`), not logged twice. :meth:`create_trigger` offers a
    ``std_srvs/srv/Trigger`` service such as ``~/reset``.
    """

    def __init__(self, node_name: str, **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.refusal: Exception | None = None
        """Why the last configure or activate failed (None when it did not)."""
        self.lifecycle_state = State.PRIMARY_STATE_UNCONFIGURED
        """The primary state the node is in or going to (``lifecycle_msgs/msg/State`` id);
        deactivating already counts as inactive."""
        self._quiet = False

    @property
    def lifecycle_label(self) -> str:
        """:attr:`lifecycle_state` as ``ros2 lifecycle get`` says it (``active``, ...)."""
        return STATE_LABELS[self.lifecycle_state]

    @property
    def configured(self) -> bool:
        """Whether the parts ``_configure`` builds exist (inactive or active)."""
        return self.lifecycle_state in (State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_ACTIVE)

    @property
    def active(self) -> bool:
        """Whether the node serves (active)."""
        return self.lifecycle_state == State.PRIMARY_STATE_ACTIVE

    def _configure(self) -> None:
        raise NotImplementedError

    def _activate(self) -> None:
        raise NotImplementedError

    def _deactivate(self) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError

    def _attempt(self, step: Callable[[], None], what: str) -> bool:
        self.refusal = None
        try:
            step()
        except Exception as exc:  # refused: back to unconfigured, the process lives on
            self.refusal = exc
            self.lifecycle_state = State.PRIMARY_STATE_UNCONFIGURED
            self._release()
            if not self._quiet:
                kind = '' if isinstance(exc, (*REFUSALS, OSError)) else f'{type(exc).__name__}: '
                self.get_logger().error(f'{what} refused: {kind}{_one_line(exc)}')
            return False
        return True

    def on_configure(self, state) -> TransitionCallbackReturn:
        if not self._attempt(self._configure, 'configure'):
            return TransitionCallbackReturn.FAILURE
        self.lifecycle_state = State.PRIMARY_STATE_INACTIVE
        return super().on_configure(state)

    def on_activate(self, state) -> TransitionCallbackReturn:
        result = super().on_activate(state)               # opens the lifecycle publishers
        if result == _SUCCESS and not self._attempt(self._activate, 'activate'):
            return TransitionCallbackReturn.ERROR          # -> on_error -> unconfigured
        if result == _SUCCESS:
            self.lifecycle_state = State.PRIMARY_STATE_ACTIVE
        return result

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.lifecycle_state = State.PRIMARY_STATE_INACTIVE
        self._deactivate()
        return super().on_deactivate(state)

    def _drop(self, to: int) -> None:
        self.lifecycle_state = to
        self._release()

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._drop(State.PRIMARY_STATE_UNCONFIGURED)
        return super().on_cleanup(state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._drop(State.PRIMARY_STATE_FINALIZED)
        return super().on_shutdown(state)

    def on_error(self, state) -> TransitionCallbackReturn:
        self._drop(State.PRIMARY_STATE_UNCONFIGURED)
        return super().on_error(state)

    def bring_up(self, activate: bool = True) -> None:
        """Configure and activate now (``autostart``); raise the refusal of either.

        ``activate=False`` only configures (the demo activates the driver once its
        subscribers are matched).
        """
        self._quiet = True
        try:
            if self.trigger_configure() != _SUCCESS or (
                    activate and self.trigger_activate() != _SUCCESS):
                raise self.refusal or RuntimeError(f'{self.get_name()}: lifecycle transition '
                                                   'failed')
        finally:
            self._quiet = False

    def create_trigger(self, name: str, action: Callable[[], str]):
        """``~/NAME`` (std_srvs/srv/Trigger): runs ``action`` while the node is configured.

        ``action()`` returns the message of a success; one of :data:`REFUSALS` it raises is a
        failure with its one line (logged as an error). An unconfigured node answers with a
        failure at once.
        """
        def serve(_request, response):
            if not self.configured:
                response.success, response.message = False, (
                    f'{self.get_name()} is not configured (ros2 lifecycle set '
                    f'{self.get_fully_qualified_name()} configure)')
                return response
            try:
                response.message, response.success = action(), True
            except REFUSALS as exc:
                response.success, response.message = False, _one_line(exc)
                self.get_logger().error(f'~/{name} failed: {response.message}')
            return response

        return self.create_service(Trigger, f'~/{name}', serve)


def run_node(name: str, make_node: Callable[[], object],
             refused: tuple[type[Exception], ...],
             body: Callable[[object, threading.Event], int], args=None) -> int:
    """A node's whole life in a console script: init, build, ``body``, destroy, shut down.

    An exception of a ``refused`` type (or :class:`ParameterError`, or a ROS argument rclpy
    cannot parse) while the node is built is printed as ``NAME: cannot start: ...``: exit 2.
    Otherwise ``body(node, stop)`` runs and its return value is the exit status; ``stop`` is
    set by SIGINT or SIGTERM (:func:`stop_signals`). rclpy's own signal handlers are off:
    they shut the context down at once, while the node's threads may still publish
    (``RCLError: publisher's context is invalid``). The node is destroyed, and only then
    rclpy shut down, however ``body`` ends.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rclpy raises RCLError (not importable as a type) for bad args
        print(f'{name}: cannot start: {_one_line(exc)}', file=sys.stderr)
        return 2
    with stop_signals() as stop:
        node = None
        try:
            try:
                node = make_node()
            except (ParameterError, *refused) as exc:
                print(f'{name}: cannot start: {_one_line(exc)}', file=sys.stderr)
                return 2
            return body(node, stop)
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()


def spin_node(name: str, make_node: Callable[[], object],
              refused: tuple[type[Exception], ...], args=None) -> int:
    """Console script of one node: spin until SIGINT or SIGTERM, then shut down in order.

    As :func:`run_node`; the executor finishes its callback, the node's ``stop()`` (if it
    has one) joins its threads: exit 0. A callback that raises ends the node with one line
    and exit 1.
    """
    def spin(node, stop: threading.Event) -> int:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.1)
        except Exception as exc:
            print(f'{name}: stopped by an error: {type(exc).__name__}: {_one_line(exc)}',
                  file=sys.stderr)
            return 1
        finally:
            if hasattr(node, 'stop'):
                node.stop()
            executor.shutdown()
        return 0

    return run_node(name, make_node, refused, spin, args)


@contextlib.contextmanager
def stop_signals(signals=(signal.SIGINT, signal.SIGTERM)) -> Iterator[threading.Event]:
    """An event that SIGINT or SIGTERM sets, for as long as the ``with`` block runs.

    The handler itself takes no lock: it writes a byte to a pipe, and a watcher thread sets
    the event. A Python handler runs on the main thread between two bytecodes, possibly while
    that thread is inside ``Event.wait`` holding the event's lock; ``Event.set`` called there
    waits for that lock forever (the signal module's documentation: no locks in handlers;
    python/cpython#126434); the player once hung so on SIGINT, in CI.
    The previous handlers are restored on exit.
    """
    stop = threading.Event()
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)

    def watch() -> None:
        while os.read(read_fd, 1):
            stop.set()

    def handler(_signum, _frame) -> None:
        with contextlib.suppress(BlockingIOError):
            os.write(write_fd, b'!')

    watcher = threading.Thread(target=watch, name='stop-signals', daemon=True)
    watcher.start()
    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield stop
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
        os.close(write_fd)
        watcher.join()
        os.close(read_fd)


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split())
