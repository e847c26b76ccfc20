"""A Dynamixel protocol 2.0 servo bus emulator on a pseudo-terminal.

The real dynamixel-sdk talks to it as to a U2D2 adapter: real packets (header FF FF FD 00, length,
instruction, CRC-16 poly 0x8005, byte stuffing), PING / READ / WRITE / SYNC_READ / SYNC_WRITE, and
the XM430-W350 / XC330-T288 control-table addresses the leader uses (shared/notes/middleware.md §4).
It also enforces what a real servo does: EEPROM writes refused while torque is on (Access error),
Goal Current limited by Current Limit (Data Limit error), and the Bus Watchdog that drops torque
when the host goes quiet.

The operator's hand is whoever calls `set_position`: the tests move the emulated joints and read
back what the host commanded.

    python -m tools.emulators.dynamixel --ids 1 2 3 4 5 6      # prints the pty path, serves until Ctrl-C
"""

from __future__ import annotations

import argparse
import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
INST_PING, INST_READ, INST_WRITE, INST_STATUS, INST_SYNC_READ, INST_SYNC_WRITE = 0x01, 0x02, 0x03, 0x55, 0x82, 0x83
ERR_INSTRUCTION, ERR_CRC, ERR_DATA_LIMIT, ERR_ACCESS = 2, 3, 6, 7

# Control table addresses (XM430-W350 and XC330-T288 share them).
ADDR_MODEL, ADDR_FIRMWARE, ADDR_ID, ADDR_BAUD, ADDR_RETURN_DELAY, ADDR_OPERATING_MODE = 0, 6, 7, 8, 9, 11
ADDR_CURRENT_LIMIT, ADDR_TORQUE_ENABLE, ADDR_HW_ERROR, ADDR_BUS_WATCHDOG = 38, 64, 70, 98
ADDR_GOAL_CURRENT, ADDR_GOAL_POSITION = 102, 116
ADDR_PRESENT_CURRENT, ADDR_PRESENT_VELOCITY, ADDR_PRESENT_POSITION = 126, 128, 132
EEPROM_END = 64

MODELS = {"XM430-W350": (1020, 1193), "XC330-T288": (1220, 910)}  # model number, Current Limit
TICKS_PER_REV = 4096


def crc16(data: bytes) -> int:
    """Dynamixel CRC-16: polynomial 0x8005, init 0, MSB first, no reflection (CRC-16/BUYPASS)."""
    crc = 0
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert FD after every FF FF FD in the instruction..params part."""
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # drop the stuffing byte
        i += 1
    return bytes(out)


def status_packet(servo_id: int, error: int, params: bytes = b"") -> bytes:
    body = stuff(bytes([INST_STATUS, error]) + params)
    length = len(body) + 2
    pkt = HEADER + bytes([servo_id, length & 0xFF, length >> 8]) + body
    c = crc16(pkt)
    return pkt + bytes([c & 0xFF, c >> 8])


@dataclass
class Servo:
    servo_id: int
    model: str = "XM430-W350"
    table: bytearray = field(default_factory=lambda: bytearray(256))
    last_comm: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        number, current_limit = MODELS[self.model]
        self.put(ADDR_MODEL, 2, number)
        self.put(ADDR_FIRMWARE, 1, 48)
        self.put(ADDR_ID, 1, self.servo_id)
        self.put(ADDR_BAUD, 1, 1)
        self.put(ADDR_RETURN_DELAY, 1, 250)
        self.put(ADDR_OPERATING_MODE, 1, 3)
        self.put(ADDR_CURRENT_LIMIT, 2, current_limit)
        self.put(ADDR_PRESENT_POSITION, 4, 2048)

    def get(self, addr: int, size: int, signed: bool = False) -> int:
        return int.from_bytes(self.table[addr : addr + size], "little", signed=signed)

    def put(self, addr: int, size: int, value: int) -> None:
        self.table[addr : addr + size] = (value % (1 << (8 * size))).to_bytes(size, "little")

    def write(self, addr: int, data: bytes) -> int:
        """Apply a host write; returns the status error (0 = ok)."""
        torque_on = self.table[ADDR_TORQUE_ENABLE] == 1
        if addr < EEPROM_END and torque_on and not (addr <= ADDR_TORQUE_ENABLE < addr + len(data)):
            return ERR_ACCESS
        if addr == ADDR_GOAL_CURRENT and len(data) >= 2:
            current = int.from_bytes(data[:2], "little", signed=True)
            if abs(current) > self.get(ADDR_CURRENT_LIMIT, 2):
                return ERR_DATA_LIMIT
        self.table[addr : addr + len(data)] = data
        if addr <= ADDR_TORQUE_ENABLE < addr + len(data) and self.table[ADDR_TORQUE_ENABLE] == 0:
            self.put(ADDR_GOAL_CURRENT, 2, 0)
        return 0

    def tick(self, now: float) -> None:
        """What the servo's firmware does between packets: current follows the goal in current
        mode with torque on; the bus watchdog drops torque when the host has gone quiet."""
        torque_on = self.table[ADDR_TORQUE_ENABLE] == 1
        watchdog = self.table[ADDR_BUS_WATCHDOG]
        if torque_on and 0 < watchdog < 0xFF and now - self.last_comm > watchdog * 0.020:
            self.put(ADDR_GOAL_CURRENT, 2, 0)
            self.table[ADDR_BUS_WATCHDOG] = 0xFF  # -1: watchdog error, as the firmware reports it
        goal = self.get(ADDR_GOAL_CURRENT, 2, signed=True) if torque_on and self.table[ADDR_OPERATING_MODE] == 0 else 0
        if self.table[ADDR_BUS_WATCHDOG] == 0xFF:
            goal = 0
        self.put(ADDR_PRESENT_CURRENT, 2, goal)


class DxlBusEmulator:
    """Serves a bus of servos on a pty; the host opens `self.port` (e.g. /dev/pts/5)."""

    def __init__(self, servos: list[Servo]) -> None:
        self.servos = {s.servo_id: s for s in servos}
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        self._slave = slave
        self._buf = bytearray()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self.packets = 0
        self.crc_errors = 0

    def start(self) -> DxlBusEmulator:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self.master)
        os.close(self._slave)

    # --- the operator's side ----------------------------------------------------------------------
    def set_position(self, servo_id: int, rad: float, velocity_rad_s: float = 0.0) -> None:
        with self._lock:
            s = self.servos[servo_id]
            s.put(ADDR_PRESENT_POSITION, 4, int(round(2048 + rad * TICKS_PER_REV / (2 * math.pi))))
            s.put(ADDR_PRESENT_VELOCITY, 4, int(round(velocity_rad_s / 0.0239691)))

    def goal_current(self, servo_id: int) -> int:
        with self._lock:
            return self.servos[servo_id].get(ADDR_GOAL_CURRENT, 2, signed=True)

    def value(self, servo_id: int, addr: int, size: int) -> int:
        with self._lock:
            return self.servos[servo_id].get(addr, size)

    # --- the bus --------------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.005)
            now = time.monotonic()
            with self._lock:
                for s in self.servos.values():
                    s.tick(now)
            if not ready:
                continue
            try:
                self._buf += os.read(self.master, 4096)
            except OSError:
                return
            while (pkt := self._next_packet()) is not None:
                self._handle(*pkt)

    def _next_packet(self) -> tuple[int, int, bytes] | None:
        buf = self._buf
        start = buf.find(HEADER)
        if start < 0:
            del buf[: max(len(buf) - 3, 0)]
            return None
        del buf[:start]
        if len(buf) < 7:
            return None
        length = buf[5] | (buf[6] << 8)
        total = 7 + length
        if len(buf) < total:
            return None
        pkt = bytes(buf[:total])
        del buf[:total]
        if crc16(pkt[:-2]) != (pkt[-2] | (pkt[-1] << 8)):
            self.crc_errors += 1
            return (pkt[4], -1, b"")
        body = unstuff(pkt[7:-2])
        return (pkt[4], body[0], body[1:])

    def _reply(self, data: bytes) -> None:
        os.write(self.master, data)

    def _handle(self, servo_id: int, inst: int, params: bytes) -> None:
        self.packets += 1
        now = time.monotonic()
        with self._lock:
            for s in self.servos.values():
                s.last_comm = now
            if inst == -1:
                if servo_id in self.servos:
                    self._reply(status_packet(servo_id, ERR_CRC))
                return
            if inst == INST_SYNC_READ:
                addr, size = params[0] | params[1] << 8, params[2] | params[3] << 8
                for sid in params[4:]:
                    if sid in self.servos:
                        self._reply(status_packet(sid, 0, bytes(self.servos[sid].table[addr : addr + size])))
                return
            if inst == INST_SYNC_WRITE:
                addr, size = params[0] | params[1] << 8, params[2] | params[3] << 8
                for i in range(4, len(params), size + 1):
                    sid = params[i]
                    if sid in self.servos:
                        self.servos[sid].write(addr, params[i + 1 : i + 1 + size])
                return
            targets = list(self.servos.values()) if servo_id == BROADCAST_ID else [self.servos.get(servo_id)]
            for s in targets:
                if s is None:
                    continue
                if inst == INST_PING:
                    self._reply(status_packet(s.servo_id, 0, bytes(s.table[0:2]) + bytes([s.table[ADDR_FIRMWARE]])))
                elif inst == INST_READ:
                    addr, size = params[0] | params[1] << 8, params[2] | params[3] << 8
                    if servo_id != BROADCAST_ID:
                        self._reply(status_packet(s.servo_id, 0, bytes(s.table[addr : addr + size])))
                elif inst == INST_WRITE:
                    err = s.write(params[0] | params[1] << 8, params[2:])
                    if servo_id != BROADCAST_ID:
                        self._reply(status_packet(s.servo_id, err))
                else:
                    self._reply(status_packet(s.servo_id, ERR_INSTRUCTION))


def leader_bus(ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)) -> DxlBusEmulator:
    """The paper's leader: XM430-W350 on shoulder and elbow, XC330-T288 on the wrists."""
    models = ["XM430-W350"] * 3 + ["XC330-T288"] * 3
    return DxlBusEmulator([Servo(i, models[k] if k < 6 else "XC330-T288") for k, i in enumerate(ids)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ids", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    args = parser.parse_args()
    bus = leader_bus(tuple(args.ids)).start()
    print(bus.port, flush=True)
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        bus.close()


if __name__ == "__main__":
    main()
