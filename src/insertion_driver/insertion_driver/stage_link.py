"""Stage driver core: serial transactions with the SHOT controller, and the worker thread
that executes commands safely (no rclpy here; ``stage_driver_node`` adapts it).

:class:`StageLink` runs one command/reply transaction at a time on a pyserial-like port
(``write``, ``read_until``, ``in_waiting``, ``reset_input_buffer``, ``close``). A move is::

    Q:  (fresh position, for the travel limits)    M:...  -> OK     G:  -> OK
    !:  -> B ... R   (polled until ready)           Q:  -> the position after the move

A reply that is missing (timeout), cut short, not printable ASCII or not what the protocol
allows is a link fault (:class:`StageLinkError`); ``NG`` is the controller refusing a command
(:class:`~insertion_driver.shot_protocol.ShotNGError`), not a fault. Bytes that arrive
unsolicited before a command are discarded and counted (line noise).

:class:`StageWorker` owns the link in its own thread; the node only calls the thread-safe
``submit_*``/``request_retract``/``update_wrench`` methods, so the executor never waits on
the port. Rules:

- one slot per command kind (manipulator, platform): latest command wins, a command replaced
  before it ran is counted as dropped; a retraction goes first and drops a pending
  manipulator command;
- every step is clamped (``insertion_driver.limits``) against the position just read;
  non-finite commands are ignored and counted;
- no motion (except the retraction) while the wrench is older than ``wrench_timeout_s`` or
  its radial force exceeds ``hard_force_limit_mN`` (refused and counted, no pose);
- on a link fault: emergency stop (``L:E``) if the port still writes, close, stop accepting
  commands, reopen with exponential backoff; give up (``fatal``) after ``max_reconnect_s``.

Pose stamps: every pose carries the time since which the stage has been at that position:
the time the controller first reported ready after the move, or the time a command that
moved nothing (clamped to zero, refused by the controller with NG) was processed. Idle
re-publications repeat that stamp unless the position changed behind the driver's back
(then: the time of the query that saw it). So "my command was executed" is: a pose on that
topic stamped later than the moment the command was sent.
"""

from __future__ import annotations

import concurrent.futures
import math
import termios
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from insertion_driver import shot_protocol as shot
from insertion_driver.backoff import Backoff
from insertion_driver.errors import ConfigError, DriverError
from insertion_driver.limits import (
    Clamped,
    CommandError,
    StageLimits,
    clamp_manipulator_step,
    clamp_platform_step,
    clamp_retract,
)

# What a failing port raises: pyserial's SerialException (an OSError), ValueError for a
# closed port, and termios.error, which pyserial lets through from tcflush/tcsetattr.
PORT_ERRORS = (OSError, ValueError, termios.error)

__all__ = ['StageLink', 'StageLinkError', 'StageWorker', 'WorkerConfig']


class StageLinkError(DriverError):
    """A fault of the serial link: no reply, a garbled reply, the port gone."""


class StageLink:
    """Command/reply transactions over one port (see the module docstring)."""

    def __init__(self, port_factory: Callable[[], object], move_timeout_s: float = 1.0,
                 poll_interval_s: float = 0.0002, settle_s: float = 0.02) -> None:
        self._factory = port_factory
        self._port = None
        self.move_timeout_s = move_timeout_s
        self.poll_interval_s = poll_interval_s
        self.settle_s = settle_s
        self.unsolicited_bytes = 0
        self.noise_events = 0
        self.transactions = 0

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> shot.Status:
        """Open the port, drop stale input, check the controller answers; its status.

        A reply to a command sent before a fault may still be on its way: the line is given
        ``settle_s`` to go quiet and flushed again, and the first handshake may be retried.
        """
        self.close()
        try:
            self._port = self._factory()
            self._port.reset_input_buffer()
            time.sleep(self.settle_s)
            self._port.reset_input_buffer()
        except PORT_ERRORS as err:
            self.close()
            raise StageLinkError(f'cannot open the stage port: {err}') from None
        error: Exception | None = None
        for _ in range(3):
            try:
                shot.parse_ready(self.transact(shot.encode_ready_query()))
                return self.query_status()
            except (StageLinkError, shot.ShotProtocolError) as err:
                error = err
        raise StageLinkError(f'controller handshake failed: {error}')

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except PORT_ERRORS:
                pass

    def transact(self, command: bytes) -> str:
        """Send one command, read its reply line.

        Raises:
            StageLinkError: the port failed, or the reply is missing, cut short or garbled.
        """
        port = self._port
        if port is None:
            raise StageLinkError('stage port not open')
        try:
            stale = port.in_waiting
            if stale:
                junk = port.read(stale)
                self.unsolicited_bytes += len(junk)
                self.noise_events += 1
            port.write(command)
            raw = port.read_until(shot.TERMINATOR, shot.MAX_REPLY_LEN + 2)
        except PORT_ERRORS as err:
            raise StageLinkError(f'stage port failed: {err}') from None
        self.transactions += 1
        try:
            return shot.decode_line(raw)
        except shot.ShotProtocolError as err:
            raise StageLinkError(f'{command.strip().decode()}: {err}') from None

    def _checked(self, command: bytes, parse):
        line = self.transact(command)
        try:
            return parse(line)
        except shot.ShotNGError:
            raise
        except shot.ShotProtocolError as err:
            raise StageLinkError(f'{command.strip().decode()}: {err}') from None

    def query_status(self) -> shot.Status:
        try:
            return self._checked(shot.encode_status_query(), shot.parse_status)
        except shot.ShotNGError as err:
            raise StageLinkError(f'Q: {err}') from None

    def move(self, pulses: list[int], clock_ns: Callable[[], int],
             read_back: bool = True) -> tuple[shot.Status | None, int]:
        """Relative move of the 7 axes; returns the status after it (None without
        ``read_back``) and the time the controller first reported ready (``clock_ns``).

        Raises:
            ShotNGError: the controller refused the move (nothing moved).
            StageLinkError: a link fault, or the move did not finish within move_timeout_s.
        """
        self._checked(shot.encode_relative_move(pulses), shot.parse_ack)
        self._checked(shot.encode_go(), shot.parse_ack)
        deadline = time.monotonic() + self.move_timeout_s
        while True:
            try:
                ready = self._checked(shot.encode_ready_query(), shot.parse_ready)
            except shot.ShotNGError as err:
                raise StageLinkError(f'!: {err}') from None
            if ready:
                stamp = clock_ns()
                break
            if time.monotonic() > deadline:
                raise StageLinkError(f'move not finished after {self.move_timeout_s} s')
            time.sleep(self.poll_interval_s)
        if not read_back:
            return None, stamp
        status = self.query_status()
        if status.busy:
            raise StageLinkError('controller busy right after reporting ready')
        return status, stamp

    def emergency_stop(self) -> bool:
        """Best effort ``L:E``; True if the controller acknowledged it."""
        port = self._port
        if port is None:
            return False
        try:
            port.reset_input_buffer()
            port.write(shot.encode_emergency_stop())
            raw = port.read_until(shot.TERMINATOR, shot.MAX_REPLY_LEN + 2)
            return raw == b'OK\r\n'
        except PORT_ERRORS:
            return False


@dataclass(frozen=True)
class WorkerConfig:
    limits: StageLimits = field(default_factory=StageLimits)
    wrench_timeout_s: float = 0.1
    hard_force_limit_mN: float = 120.0
    idle_period_s: float = 0.2
    reconnect_initial_s: float = 0.05
    reconnect_max_s: float = 1.0
    max_reconnect_s: float = 10.0
    # A move is clamped against the position read just before it, unless the last read is
    # younger than this (0: always read; a cache saves one transaction per streamed step,
    # and a position changed behind the driver's back is seen at the next idle poll).
    position_cache_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ('wrench_timeout_s', 'hard_force_limit_mN', 'idle_period_s',
                     'reconnect_initial_s', 'reconnect_max_s', 'max_reconnect_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f'{name} must be a finite positive number, got {value!r}')
        if not (math.isfinite(self.position_cache_s) and 0 <= self.position_cache_s <= 1.0):
            raise ConfigError(f'position_cache_s must be in [0, 1] s, '
                              f'got {self.position_cache_s!r}')


_COUNTERS = (
    'commands', 'moves', 'null_steps', 'clamped', 'nonfinite_ignored', 'dropped_superseded',
    'refused_stale_wrench', 'refused_force_limit', 'rejected_link_down', 'controller_ng',
    'retracts', 'link_faults', 'reconnects', 'emergency_stops', 'idle_queries',
    'readback_mismatches',
)


class StageWorker:
    """The stage's command executor thread; see the module docstring."""

    def __init__(self, link: StageLink, config: WorkerConfig,
                 clock_ns: Callable[[], int],
                 on_pose: Callable[[str, tuple[int, ...], int], None],
                 log: Callable[[str, str], None] | None = None,
                 wrench_source: Callable[[], tuple[float, float, float, float] | None]
                 | None = None) -> None:
        self._link = link
        # Pulled by the worker before each gate check: the newest (fx, fy, fz mN, monotonic
        # receipt time) not yet seen, or None (``update_wrench`` pushes instead).
        self._wrench_source = wrench_source
        self._config = config
        self._clock_ns = clock_ns
        self._on_pose = on_pose
        self._log = log or (lambda level, message: None)
        self._cond = threading.Condition()
        self._manip: tuple[float, float, float] | None = None
        self._platform: tuple[tuple[float, float, float], float] | None = None
        self._retracts: list[concurrent.futures.Future] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='stage-worker', daemon=True)
        self._link_up = False
        self._wrench: tuple[float, float, float, float] | None = None   # fx fy fz mN, t_rx
        self.counters = dict.fromkeys(_COUNTERS, 0)
        self.last_command_ms = math.nan     # dequeue -> pose published, incl. the queries
        self.max_command_ms = 0.0
        self.fatal: str | None = None
        self._positions: tuple[int, ...] | None = None
        self._positions_read = -math.inf       # monotonic time of the last position read
        self._stamps = {'manipulator': 0, 'platform': 0}
        self.last_clamp: tuple[str, ...] = ()

    # -- thread-safe API (executor side) ----------------------------------------------------
    @property
    def config(self) -> WorkerConfig:
        return self._config

    def set_config(self, config: WorkerConfig) -> None:
        self._config = config          # an atomic reference swap; read once per command

    @property
    def link_up(self) -> bool:
        return self._link_up

    @property
    def positions(self) -> tuple[int, ...] | None:
        return self._positions

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and close the port (idempotent); pending retractions fail."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self._link.close()
        with self._cond:
            for future in self._retracts:
                if not future.done():
                    future.set_result((False, 'driver shutting down'))
            self._retracts.clear()

    def update_wrench(self, fx_mN: float, fy_mN: float, fz_mN: float) -> None:
        self._wrench = (fx_mN, fy_mN, fz_mN, time.monotonic())

    def _accept(self, values) -> bool:
        self.counters['commands'] += 1
        if not all(math.isfinite(v) for v in values):
            self.counters['nonfinite_ignored'] += 1
            return False
        if not self._link_up:
            self.counters['rejected_link_down'] += 1
            return False
        return True

    def submit_manipulator(self, step_um) -> bool:
        """Queue a manipulator step [dx, dy, dz] (um); False if ignored (not finite, link
        down). Replaces a queued one that has not run yet."""
        step = tuple(float(v) for v in step_um)
        with self._cond:
            if not self._accept(step):
                return False
            if self._manip is not None:
                self.counters['dropped_superseded'] += 1
            self._manip = step
            self._cond.notify()
        return True

    def submit_platform(self, rotation_rad, dz_um: float) -> bool:
        rotation = tuple(float(v) for v in rotation_rad)
        with self._cond:
            if not self._accept((*rotation, float(dz_um))):
                return False
            if self._platform is not None:
                self.counters['dropped_superseded'] += 1
            self._platform = (rotation, float(dz_um))
            self._cond.notify()
        return True

    def request_retract(self) -> concurrent.futures.Future:
        """Queue the retraction; the future resolves to (success, message)."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        with self._cond:
            if not self._link_up:
                future.set_result((False, 'stage link is down'))
                return future
            self._retracts.append(future)
            self._cond.notify()
        return future

    def stats(self) -> dict:
        link = self._link
        return {
            **self.counters,
            'link_up': self._link_up,
            'fatal': self.fatal,
            'unsolicited_bytes': link.unsolicited_bytes,
            'line_noise_events': link.noise_events,
            'transactions': link.transactions,
            'last_command_ms': None if math.isnan(self.last_command_ms) else round(
                self.last_command_ms, 3),
            'max_command_ms': round(self.max_command_ms, 3),
            'positions': None if self._positions is None else list(self._positions),
            'last_clamp': list(self.last_clamp),
        }

    # -- the thread -------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._loop()
        except Exception as err:   # noqa: BLE001 - a dead worker must not go unnoticed
            self.fatal = f'stage worker crashed: {err!r}'
            self._log('fatal', self.fatal)
            self._set_link(False)

    def _loop(self) -> None:
        if not self._connect():
            return
        while not self._stop.is_set():
            with self._cond:
                if not (self._manip or self._platform or self._retracts):
                    self._cond.wait(self._config.idle_period_s)
                retract = self._retracts.pop(0) if self._retracts else None
                manip = platform = None
                if retract is not None:
                    if self._manip is not None:
                        self.counters['dropped_superseded'] += 1
                        self._manip = None
                elif self._manip is not None:
                    manip, self._manip = self._manip, None
                elif self._platform is not None:
                    platform, self._platform = self._platform, None
            if self._stop.is_set():
                if retract is not None:
                    retract.set_result((False, 'driver shutting down'))
                break
            start = time.perf_counter()
            try:
                if retract is not None:
                    self._retract(retract)
                elif manip is not None:
                    self._manipulator(manip)
                elif platform is not None:
                    self._platform_move(*platform)
                else:
                    self._idle()
                    continue
                self.last_command_ms = (time.perf_counter() - start) * 1e3
                self.max_command_ms = max(self.max_command_ms, self.last_command_ms)
            except StageLinkError as err:
                if retract is not None and not retract.done():
                    retract.set_result((False, f'link fault: {err}'))
                if not self._fault(err):
                    return

    def _gate(self) -> str | None:
        """Why motion is refused now, or None."""
        if self._wrench_source is not None:
            newest = self._wrench_source()
            if newest is not None:
                self._wrench = newest
        wrench = self._wrench
        config = self._config
        if wrench is None or time.monotonic() - wrench[3] > config.wrench_timeout_s:
            self.counters['refused_stale_wrench'] += 1
            return 'stale wrench'
        radial = math.hypot(wrench[0], wrench[1])
        if not math.isfinite(radial) or radial > config.hard_force_limit_mN:
            self.counters['refused_force_limit'] += 1
            return f'radial force {radial:.1f} mN over the hard limit'
        return None

    def _publish(self, group: str, positions: tuple[int, ...], stamp: int) -> None:
        self._stamps[group] = stamp
        self._on_pose(group, positions, stamp)

    def _execute(self, group: str, clamped: Clamped, offset: int) -> bool:
        """Send the clamped pulses (axes offset+1...) and publish the group's pose."""
        if clamped.clamped:
            self.counters['clamped'] += 1
            self.last_clamp = clamped.reasons
        pulses = [0] * shot.NUM_AXES
        pulses[offset:offset + len(clamped.pulses)] = clamped.pulses
        if clamped.is_null:
            self.counters['null_steps'] += 1
            self._publish(group, self._positions, self._clock_ns())
            return True
        try:
            _, stamp = self._link.move(pulses, self._clock_ns, read_back=False)
        except shot.ShotNGError:
            self.counters['controller_ng'] += 1
            self._log('warn', f'controller refused the move {pulses} (NG)')
            self._set_positions(self._link.query_status().positions)
            self._publish(group, self._positions, self._clock_ns())
            return False
        self.counters['moves'] += 1
        # Publish the pose the move must have reached at once, then read it back: the
        # waiting policy gets its answer a transaction earlier; a mismatch is corrected.
        previous = self._positions
        expected = tuple(p + d for p, d in zip(previous, pulses, strict=True))
        self._set_positions(expected)
        self._publish(group, expected, stamp)
        status = self._link.query_status()
        if status.busy:
            raise StageLinkError('controller busy right after reporting ready')
        if status.positions != expected:
            self.counters['readback_mismatches'] += 1
            self._log('warn', f'position after the move {list(status.positions)} differs from '
                              f'the commanded {list(expected)}')
            self._set_positions(status.positions)
            self._publish(group, status.positions, stamp)
        other = 'platform' if group == 'manipulator' else 'manipulator'
        if self._group_changed(other, previous, status.positions):
            self._publish(other, status.positions, stamp)
        return True

    def _set_positions(self, positions) -> None:
        self._positions = positions
        self._positions_read = time.monotonic()

    def _fresh_positions(self) -> None:
        """The position for clamping: read now unless the cached one is recent enough."""
        if (self._positions is None or time.monotonic() - self._positions_read
                > self._config.position_cache_s):
            self._set_positions(self._link.query_status().positions)

    @staticmethod
    def _group_changed(group: str, old, new) -> bool:
        axes = slice(0, 3) if group == 'manipulator' else slice(3, 7)
        return old is None or tuple(old[axes]) != tuple(new[axes])

    def _manipulator(self, step: tuple[float, float, float]) -> None:
        if self._gate() is not None:
            return
        self._fresh_positions()
        try:
            clamped = clamp_manipulator_step(self._positions[:3], step, self._config.limits)
        except CommandError:        # filtered at submission; kept for safety
            self.counters['nonfinite_ignored'] += 1
            return
        self._execute('manipulator', clamped, 0)

    def _platform_move(self, rotation, dz_um: float) -> None:
        if self._gate() is not None:
            return
        self._fresh_positions()
        try:
            clamped = clamp_platform_step(self._positions[3:], rotation, dz_um,
                                          self._config.limits)
        except CommandError:
            self.counters['nonfinite_ignored'] += 1
            return
        self._execute('platform', clamped, 3)

    def _retract(self, future: concurrent.futures.Future) -> None:
        self.counters['retracts'] += 1
        self._set_positions(self._link.query_status().positions)
        clamped = clamp_retract(self._positions[:3], self._config.limits)
        moved = self._execute('manipulator', clamped, 0)
        res = self._config.limits.um_per_pulse
        z_um = self._positions[2] * res
        if moved:
            future.set_result((True, f'retracted by {-clamped.pulses[2] * res:g} um to '
                                     f'z = {z_um:g} um'))
        else:
            future.set_result((False, f'controller refused the retraction (z = {z_um:g} um)'))

    def _idle(self) -> None:
        self.counters['idle_queries'] += 1
        status = self._link.query_status()
        now = self._clock_ns()
        previous = self._positions
        self._set_positions(status.positions)
        for group in ('manipulator', 'platform'):
            stamp = now if self._group_changed(group, previous, status.positions) \
                else self._stamps[group]
            self._publish(group, status.positions, stamp)

    # -- faults ----------------------------------------------------------------------------
    def _set_link(self, up: bool) -> None:
        with self._cond:
            self._link_up = up
            if not up:
                dropped = (self._manip is not None) + (self._platform is not None)
                self.counters['dropped_superseded'] += dropped
                self._manip = self._platform = None
                for future in self._retracts:
                    future.set_result((False, 'stage link is down'))
                self._retracts.clear()

    def _fault(self, err: StageLinkError) -> bool:
        """Stop, close, reconnect with backoff. False when giving up (``fatal`` set)."""
        self._set_link(False)
        self.counters['link_faults'] += 1
        self._log('error', f'stage link fault: {err}; stopping and reconnecting')
        if self._link.emergency_stop():
            self.counters['emergency_stops'] += 1
        self._link.close()
        return self._connect()

    def _connect(self) -> bool:
        config = self._config
        backoff = Backoff(config.reconnect_initial_s, config.reconnect_max_s,
                          config.max_reconnect_s)
        while not self._stop.is_set():
            try:
                status = self._link.open()
            except (StageLinkError, shot.ShotProtocolError) as err:
                self._link.close()
                wait = backoff.next_wait()
                if wait is None:
                    self.fatal = (f'stage controller unreachable for {backoff.waited_s:.1f} s: '
                                  f'{err}')
                    self._log('fatal', self.fatal)
                    return False
                if backoff.failures == 1:
                    self._log('warn', f'stage controller not reachable ({err}); retrying')
                self._stop.wait(wait)
                continue
            reconnected = self._positions is not None
            now = self._clock_ns()
            self._set_positions(status.positions)
            self._log('info', f'stage controller connected, positions {list(status.positions)}')
            self._set_link(True)
            if reconnected:                  # counted once the link is up (no window between)
                self.counters['reconnects'] += 1
            for group in ('manipulator', 'platform'):
                self._publish(group, status.positions, now)
            return True
        return False
