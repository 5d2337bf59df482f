"""Vehicle operations as MAVSDK runs them: commands and parameters with retries (pure).

An operation is a generator that yields steps (SendCommand, SetParam, GetParam)
and receives each step's StepResult; what it returns becomes the service reply.
The runner resends a command until its COMMAND_ACK (``interval_s`` apart, at
most ``sends`` times; TIMEOUT after ``timeout_s``; MAV_RESULT_IN_PROGRESS
extends the wait), and a parameter request until the matching PARAM_VALUE.
Only one command per MAV_CMD id is in flight (an ACK names only the command):
later ones queue. Time is passed in (seconds); sending is injected.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

from bridge.msgs import ServiceResult

MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
                    9: "COMMAND_UNSUPPORTED_MAV_FRAME"}
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
NAN = float("nan")


def result_name(result: int) -> str:
    return MAV_RESULT_NAMES.get(result, f"MAV_RESULT({result})")


@dataclass
class SendCommand:
    command: int
    params: tuple[float, float, float, float, float, float, float] = (NAN,) * 7
    sends: int = 4
    interval_s: float = 0.5
    timeout_s: float = 2.0


@dataclass
class SetParam:
    name: str
    value: float
    is_int: bool = False
    sends: int = 6
    interval_s: float = 0.5
    timeout_s: float = 3.0


@dataclass
class GetParam:
    name: str
    sends: int = 6
    interval_s: float = 0.5
    timeout_s: float = 3.0


@dataclass
class StepResult:
    result: ServiceResult
    reason: str = ""
    mav_result: int = -1
    value: float | None = None

    @property
    def ok(self) -> bool:
        return self.result is ServiceResult.OK


Operation = Generator[Any, StepResult, StepResult]


def encode_param_value(value: float, is_int: bool, bytewise: bool) -> tuple[float, int]:
    """(param_value float as sent, param_type). PX4 sends INT32 bytewise in the float."""
    if not is_int:
        return float(value), MAV_PARAM_TYPE_REAL32
    iv = int(round(value))
    if bytewise:
        return struct.unpack("<f", struct.pack("<i", iv))[0], MAV_PARAM_TYPE_INT32
    return float(iv), MAV_PARAM_TYPE_INT32


def decode_param_value(raw: float, param_type: int, bytewise: bool) -> float:
    if param_type in (1, 2, 3, 4, 5, 6) and bytewise:  # (U)INT8/16/32 carried bytewise
        iv = struct.unpack("<i", struct.pack("<f", raw))[0]
        if param_type in (1, 3, 5):
            iv &= (1 << (8 * (1 << ((param_type - 1) // 2)))) - 1
        return float(iv)
    return float(raw)


@dataclass
class _Txn:
    task: "_Task"
    step: Any
    start_s: float
    next_send_s: float = 0.0
    sent: int = 0
    deadline_s: float = 0.0
    started: bool = False
    sent_value: float | None = None


@dataclass
class _Task:
    gen: Operation
    done: Callable[[StepResult], None]
    txn: _Txn | None = None


@dataclass
class OperationRunner:
    send_command: Callable[[int, tuple, int], None]  # (command, params, confirmation)
    send_param_set: Callable[[str, float, int], None]  # (name, value as sent, param_type)
    send_param_read: Callable[[str], None]
    bytewise_params: Callable[[], bool] = lambda: True
    tasks: list[_Task] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=lambda: {"commands_sent": 0, "command_timeouts": 0,
                                                              "params_sent": 0, "param_timeouts": 0})

    # --------------------------------------------------------------- tasks
    def start(self, op: Operation, done: Callable[[StepResult], None], now_s: float) -> None:
        task = _Task(op, done)
        self.tasks.append(task)
        self._advance(task, None, now_s)

    def _advance(self, task: _Task, value: StepResult | None, now_s: float) -> None:
        try:
            step = task.gen.send(value) if value is not None or task.txn is not None else next(task.gen)
        except StopIteration as stop:
            self._finish(task, stop.value if isinstance(stop.value, StepResult)
                         else StepResult(ServiceResult.ERROR, "operation returned no result"))
            return
        except Exception as exc:  # an operation bug must still answer
            self._finish(task, StepResult(ServiceResult.ERROR, f"operation failed: {exc!r}"))
            return
        if isinstance(step, StepResult):  # an operation may yield a final answer
            task.gen.close()
            self._finish(task, step)
            return
        task.txn = _Txn(task, step, now_s)
        self._try_start(task.txn, now_s)

    def _finish(self, task: _Task, result: StepResult) -> None:
        if task in self.tasks:
            self.tasks.remove(task)
        task.txn = None
        task.done(result)
        # a finished command may unblock a queued one with the same id
        for other in self.tasks:
            if other.txn is not None and not other.txn.started:
                self._try_start(other.txn, self._now_hint)

    _now_hint: float = 0.0

    def _busy(self, txn: _Txn) -> bool:
        for t in self.tasks:
            o = t.txn
            if o is None or o is txn or not o.started:
                continue
            if isinstance(txn.step, SendCommand) and isinstance(o.step, SendCommand) and o.step.command == txn.step.command:
                return True
            if (isinstance(txn.step, (SetParam, GetParam)) and isinstance(o.step, (SetParam, GetParam))
                    and o.step.name == txn.step.name):
                return True
        return False

    def _try_start(self, txn: _Txn, now_s: float) -> None:
        if self._busy(txn):
            return
        txn.started = True
        txn.deadline_s = now_s + txn.step.timeout_s
        self._send(txn, now_s)

    def _send(self, txn: _Txn, now_s: float) -> None:
        step = txn.step
        if isinstance(step, SendCommand):
            self.send_command(step.command, step.params, min(txn.sent, 255))
            self.counters["commands_sent"] += 1
        elif isinstance(step, SetParam):
            value, ptype = encode_param_value(step.value, step.is_int, self.bytewise_params())
            txn.sent_value = value
            self.send_param_set(step.name, value, ptype)
            self.counters["params_sent"] += 1
        else:
            self.send_param_read(step.name)
            self.counters["params_sent"] += 1
        txn.sent += 1
        txn.next_send_s = now_s + step.interval_s if txn.sent < step.sends else math.inf

    def _complete(self, txn: _Txn, result: StepResult, now_s: float) -> None:
        task = txn.task
        self._now_hint = now_s
        self._advance(task, result, now_s)

    # ------------------------------------------------------------- inputs
    def on_command_ack(self, command: int, result: int, now_s: float) -> bool:
        """True if the ACK belonged to one of our commands."""
        for task in list(self.tasks):
            txn = task.txn
            if txn is None or not txn.started or not isinstance(txn.step, SendCommand) or txn.step.command != command:
                continue
            if result == MAV_RESULT_IN_PROGRESS:  # keep waiting, stop resending
                txn.next_send_s = math.inf
                txn.deadline_s = max(txn.deadline_s, now_s + txn.step.timeout_s)
                return True
            if result == MAV_RESULT_ACCEPTED:
                res = StepResult(ServiceResult.OK, "", result)
            else:
                res = StepResult(ServiceResult.DENIED, f"FCU answered {result_name(result)} to command {command}", result)
            self._complete(txn, res, now_s)
            return True
        return False

    def on_param_value(self, name: str, raw_value: float, param_type: int, now_s: float) -> bool:
        used = False
        for task in list(self.tasks):
            txn = task.txn
            if txn is None or not txn.started or not isinstance(txn.step, (SetParam, GetParam)) or txn.step.name != name:
                continue
            value = decode_param_value(raw_value, param_type, self.bytewise_params())
            if isinstance(txn.step, SetParam):
                want = decode_param_value(txn.sent_value if txn.sent_value is not None else math.nan,
                                          param_type, self.bytewise_params())
                same = value == want or (math.isfinite(value) and math.isclose(value, want, rel_tol=1e-6, abs_tol=1e-9))
                if not same:
                    continue  # an echo of the old value: keep waiting (MAVSDK does)
            self._complete(txn, StepResult(ServiceResult.OK, "", -1, value), now_s)
            used = True
        return used

    def tick(self, now_s: float) -> None:
        self._now_hint = now_s
        for task in list(self.tasks):
            txn = task.txn
            if txn is None or not txn.started:
                continue
            if now_s >= txn.deadline_s:
                if isinstance(txn.step, SendCommand):
                    self.counters["command_timeouts"] += 1
                    what = f"command {txn.step.command}: no COMMAND_ACK after {txn.sent} sends in {txn.step.timeout_s:.1f} s"
                else:
                    self.counters["param_timeouts"] += 1
                    what = f"param {txn.step.name}: no matching PARAM_VALUE after {txn.sent} sends in {txn.step.timeout_s:.1f} s"
                self._complete(txn, StepResult(ServiceResult.TIMEOUT, what), now_s)
            elif now_s >= txn.next_send_s:
                self._send(txn, now_s)

    def next_deadline(self) -> float:
        t = math.inf
        for task in self.tasks:
            txn = task.txn
            if txn is not None and txn.started:
                t = min(t, txn.deadline_s, txn.next_send_s)
        return t

    def abort_all(self, result: StepResult) -> None:
        for task in list(self.tasks):
            task.gen.close()
            self._finish(task, result)
