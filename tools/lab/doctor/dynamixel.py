"""The checks of one `dynamixel` leader: the servo bus scanned (reads only: nothing is written to a
servo) and judged against the config, and the calibration's offsets and signs."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tools.lab.doctor.check import FAIL, OK, Check, _fmt_vec

if TYPE_CHECKING:
    from core.config import ActorConfig, LeaderParams

# Dynamixel control table (XM430-W350 and XC330-T288; the rest is in actors/backends/dynamixel.py).
ADDR_FIRMWARE, ADDR_HARDWARE_ERROR = 6, 70
MODEL_NAMES = {1020: "XM430-W350", 1220: "XC330-T288"}
OPERATING_MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended position", 5: "current-based position", 16: "PWM"}
HARDWARE_ERRORS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}
MAX_OFFSET_RAD = 2 * math.pi  # a calibration offset beyond one turn is a typo, not a calibration


def scan_bus(port: str, baudrate: int, ids: tuple[int, ...]) -> dict[str, Any]:
    """A broadcast ping and, per configured id, ping + reads of the control table. Reads only."""
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    from actors.backends.dynamixel import ADDR_CURRENT_LIMIT, ADDR_OPERATING_MODE, ADDR_TORQUE_ENABLE

    if port.startswith("/") and not Path(port).exists():
        return {"error": f"{port}: no such serial port (is the U2D2 plugged in?)"}
    handler = PortHandler(port)
    try:
        opened = handler.openPort()
    except Exception as exc:  # pyserial's SerialException, OSError
        return {"error": f"{port}: cannot open the serial port ({exc})"}
    if not opened:
        return {"error": f"{port}: cannot open the serial port"}
    try:
        if not handler.setBaudRate(baudrate):
            return {"error": f"{port}: cannot set {baudrate} baud"}
        ph = PacketHandler(2.0)
        found, _ = ph.broadcastPing(handler)
        servos: dict[int, dict[str, Any]] = {}
        reads = (
            ("firmware", ADDR_FIRMWARE, 1),
            ("operating_mode", ADDR_OPERATING_MODE, 1),
            ("current_limit", ADDR_CURRENT_LIMIT, 2),
            ("torque_enabled", ADDR_TORQUE_ENABLE, 1),
            ("hardware_error", ADDR_HARDWARE_ERROR, 1),
        )
        for i in ids:
            model, res, _err = ph.ping(handler, i)
            if res != COMM_SUCCESS:
                servos[i] = {"id": i, "answers": False, "error": ph.getTxRxResult(res)}
                continue
            info: dict[str, Any] = {"id": i, "answers": True, "model_number": model}
            for key, addr, size in reads:
                fn = ph.read1ByteTxRx if size == 1 else ph.read2ByteTxRx
                value, res, _err = fn(handler, i, addr)
                info[key] = value if res == COMM_SUCCESS else None
            servos[i] = info
        return {"broadcast": {int(k): list(v) for k, v in found.items()}, "servos": servos}
    finally:
        handler.closePort()


def _hardware_errors(bits: int) -> str:
    return ", ".join(name for bit, name in HARDWARE_ERRORS.items() if bits & (1 << bit)) or f"0x{bits:02x}"


def _group(rows: list[tuple[int, str]]) -> str:
    """[(1, "a"), (2, "a"), (3, "b")] -> "ids 1, 2: a; id 3: b"."""
    groups: dict[str, list[int]] = {}
    for i, text in rows:
        groups.setdefault(text, []).append(i)
    return "; ".join(f"id{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))}: {text}" for text, ids in groups.items())


def judge_bus(scan: dict, params: LeaderParams, target: str = "") -> Check:
    from actors.backends.dynamixel import MODE_CURRENT, UNITS_PER_NM

    where = f"{params.port} at {params.baudrate} baud"
    if "error" in scan:
        return Check("dynamixel_bus", FAIL, scan["error"], target, {"port": params.port})
    servos, problems, rows = scan["servos"], [], []
    missing = [i for i in params.ids if not servos[i]["answers"]]
    unexpected = sorted(set(scan["broadcast"]) - set(params.ids))
    if missing:
        problems.append(
            "no answer from servo id " + ", ".join(map(str, missing)) + f" (configured ids {list(params.ids)}: cable, power, id?)"
        )
    if unexpected:
        problems.append("unexpected servo id " + ", ".join(map(str, unexpected)) + " on the bus (not in ids)")
    clip = params.feedback.torque_limit_nm
    for k, i in enumerate(params.ids):
        s = servos[i]
        if not s["answers"]:
            continue
        model = s["model_number"]
        s["model"] = MODEL_NAMES.get(model)
        s["joint"] = k
        s["operating_mode_name"] = OPERATING_MODES.get(s["operating_mode"])
        if model not in UNITS_PER_NM:
            problems.append(f"servo {i} (joint {k}): model number {model} is neither XM430-W350 (1020) nor XC330-T288 (1220)")
            continue
        needed = math.ceil(clip[k] * UNITS_PER_NM[model])
        s["current_needed"] = needed
        limit = s["current_limit"]
        if limit is None or s["firmware"] is None or s["operating_mode"] is None:
            problems.append(f"servo {i} (joint {k}): its control table could not be read")
            continue
        if limit < needed:
            problems.append(
                f"servo {i} (joint {k}): Current Limit {limit} (address 38) is below the {needed} units of the"
                f" {clip[k]:g} Nm feedback clip (feedback.torque_limit_nm[{k}])"
            )
        if s["hardware_error"]:
            problems.append(f"servo {i} (joint {k}): hardware error ({_hardware_errors(s['hardware_error'])}): power-cycle it")
        mode = f"{s['operating_mode']} ({s['operating_mode_name'] or 'unknown'})"
        rows.append((i, f"{s['model']}, firmware {s['firmware']}, mode {mode}, Current Limit {limit} >= {needed}"))
    values = {
        "port": params.port,
        "baudrate": params.baudrate,
        "ids": list(params.ids),
        "missing": missing,
        "unexpected": unexpected,
        "servos": [servos[i] for i in params.ids],
    }
    if problems:
        return Check("dynamixel_bus", FAIL, f"{where}: " + "; ".join(problems), target, values)
    return Check(
        "dynamixel_bus",
        OK,
        f"{where}: ids {list(params.ids)} answer, no other id: {_group(rows)} (the leader sets mode {MODE_CURRENT} = current"
        " at start; the limit against the units of its feedback clip)",
        target,
        values,
    )


def judge_calibration(params: LeaderParams, target: str = "") -> Check:
    """The leader's offsets and signs (inline in the config: the leader reads no calibration file)."""
    offsets, signs = list(params.offsets), list(params.signs)
    values = {"offsets": offsets, "signs": signs, "source": "config"}
    problems = []
    if len(offsets) != 6 or len(signs) != 6:
        problems.append(f"expected 6 offsets and 6 signs, got {len(offsets)} and {len(signs)}")
    bad_signs = [k for k, s in enumerate(signs) if s not in (-1, 1)]
    if bad_signs:
        problems.append("signs[" + ", ".join(map(str, bad_signs)) + "] are not +1 or -1")
    bad = [k for k, o in enumerate(offsets) if not (math.isfinite(o) and abs(o) <= MAX_OFFSET_RAD)]
    if bad:
        problems.append(
            "offsets["
            + ", ".join(map(str, bad))
            + f"] = {[offsets[k] for k in bad]} rad are beyond one turn (+-{MAX_OFFSET_RAD:.3f})"
        )
    if offsets and all(o == 0.0 for o in offsets):
        problems.append(f"all 6 offsets are 0: the leader is not calibrated (set actors.{target or '<leader>'}.offsets)")
    where = "actors.{}.offsets/signs".format(target or "leader")
    if problems:
        return Check("leader_calibration", FAIL, f"{where}: " + "; ".join(problems), target, values)
    return Check(
        "leader_calibration",
        OK,
        f"{where}: offsets {_fmt_vec(offsets)} rad, signs {signs} (from the config; the leader reads no calibration file)",
        target,
        values,
    )


def leader_checks(actor: ActorConfig) -> list[Check]:
    p = actor.params
    return [judge_bus(scan_bus(p.port, p.baudrate, p.ids), p, actor.name), judge_calibration(p, actor.name)]
