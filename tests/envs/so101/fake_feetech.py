"""A fake serial line with Feetech STS3215 servos on it: the only fake in the SO-101 tests.

It sits at the lowest boundary, pyserial's ``serial.Serial`` as the Feetech SDK's
``PortHandler`` opens it: everything above (LeRobot's ``SOFollower`` / ``BiSOFollower``,
``FeetechMotorsBus``, the SDK's ``PacketHandler`` / ``GroupSyncRead`` / ``GroupSyncWrite``) is
the real code, and the bytes they send are parsed as Feetech protocol-0 instruction packets
(ping, read, write, sync read, sync write) against a register file per motor. Every write is
recorded with its register name and value. A motor with torque on moves to its goal at once,
clamped to its position limits, as the servo's firmware clamps.
"""

from __future__ import annotations

import types
from dataclasses import dataclass

import serial
from lerobot.motors.encoding_utils import decode_sign_magnitude, encode_sign_magnitude
from lerobot.motors.feetech.tables import MODEL_ENCODING_TABLE, MODEL_NUMBER_TABLE, STS_SMS_SERIES_CONTROL_TABLE

PING, READ, WRITE, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x82, 0x83
BROADCAST = 0xFE
REGISTERS = STS_SMS_SERIES_CONTROL_TABLE  # name -> (address, size)
NAME_AT = {addr: name for name, (addr, _) in REGISTERS.items()}
SIGN_BITS = MODEL_ENCODING_TABLE["sts3215"]  # name -> sign bit (sign-magnitude registers)


@dataclass(frozen=True)
class Write:
    motor_id: int
    register: str
    value: int          # decoded (sign-magnitude registers as signed ints)
    instruction: str    # "write" or "sync_write"


class FakeServo:
    """One STS3215's control table."""

    def __init__(self, motor_id: int, *, homing_offset: int = 0, range_min: int = 0, range_max: int = 4095,
                 position: int = 2048) -> None:
        self.memory = bytearray(256)
        self.id = motor_id
        self.set("Firmware_Major_Version", 3)
        self.set("Firmware_Minor_Version", 10)
        self.set("Model_Number", MODEL_NUMBER_TABLE["sts3215"])
        self.set("ID", motor_id)
        self.set("Homing_Offset", homing_offset)
        self.set("Min_Position_Limit", range_min)
        self.set("Max_Position_Limit", range_max)
        self.set("Present_Position", position)
        self.set("Torque_Enable", 0)

    def get(self, name: str) -> int:
        addr, size = REGISTERS[name]
        raw = int.from_bytes(self.memory[addr:addr + size], "little")
        return decode_sign_magnitude(raw, SIGN_BITS[name]) if name in SIGN_BITS else raw

    def set(self, name: str, value: int) -> None:
        addr, size = REGISTERS[name]
        raw = encode_sign_magnitude(value, SIGN_BITS[name]) if name in SIGN_BITS else value
        self.memory[addr:addr + size] = int(raw).to_bytes(size, "little")

    def write_bytes(self, addr: int, data: bytes) -> None:
        self.memory[addr:addr + len(data)] = data
        if NAME_AT.get(addr) == "Goal_Position" and self.get("Torque_Enable"):
            goal = self.get("Goal_Position")
            self.set("Present_Position", min(max(goal, self.get("Min_Position_Limit")), self.get("Max_Position_Limit")))


class FakeFeetechLine:
    """The servos daisy-chained on one port, and the log of every write they received."""

    def __init__(self, servos: list[FakeServo]) -> None:
        self.servos = {s.id: s for s in servos}
        self.writes: list[Write] = []
        self.is_open = False
        self._rx = bytearray()

    # pyserial's Serial, as the Feetech SDK uses it
    def write(self, data) -> int:
        self._handle(bytes(data))
        return len(data)

    def read(self, size: int = 1) -> bytes:
        out, self._rx = bytes(self._rx[:size]), self._rx[size:]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def close(self) -> None:
        self.is_open = False

    # the protocol
    def _status(self, motor_id: int, params: bytes = b"") -> None:
        body = bytes([motor_id, len(params) + 2, 0]) + params
        self._rx += b"\xff\xff" + body + bytes([~sum(body) & 0xFF])

    def _record(self, servo: FakeServo, addr: int, data: bytes, instruction: str) -> None:
        servo.write_bytes(addr, data)
        name = NAME_AT.get(addr, f"@{addr}")
        self.writes.append(Write(servo.id, name, servo.get(name) if name in REGISTERS else data[0], instruction))

    def _handle(self, packet: bytes) -> None:
        assert packet[:2] == b"\xff\xff", f"not a Feetech packet: {packet!r}"
        motor_id, length, instruction = packet[2], packet[3], packet[4]
        params = packet[5:4 + length - 1]
        assert (~sum(packet[2:-1]) & 0xFF) == packet[-1], "bad checksum"
        if instruction == SYNC_WRITE:
            addr, size = params[0], params[1]
            for i in range(2, len(params), size + 1):
                self._record(self.servos[params[i]], addr, params[i + 1:i + 1 + size], "sync_write")
        elif instruction == SYNC_READ:
            addr, size = params[0], params[1]
            for servo_id in params[2:]:
                if servo_id in self.servos:
                    self._status(servo_id, bytes(self.servos[servo_id].memory[addr:addr + size]))
        elif motor_id in self.servos:
            servo = self.servos[motor_id]
            if instruction == PING:
                self._status(motor_id)
            elif instruction == READ:
                self._status(motor_id, bytes(servo.memory[params[0]:params[0] + params[1]]))
            elif instruction == WRITE:
                self._record(servo, params[0], params[1:], "write")
                self._status(motor_id)

    # queries for tests
    def written(self, register: str, instruction: str | None = None) -> list[Write]:
        return [w for w in self.writes if w.register == register and instruction in (None, w.instruction)]


def install(monkeypatch, lines: dict[str, FakeFeetechLine]) -> None:
    """Make the Feetech SDK open ``lines[port]`` instead of a serial device (unknown ports fail as
    pyserial fails on a missing device) and make exactly those ports exist for the backend's check."""
    import scservo_sdk.port_handler as port_handler

    def open_line(port: str, **_: object) -> FakeFeetechLine:
        if port not in lines:
            raise serial.SerialException(f"[Errno 2] could not open port {port}: No such file or directory")
        lines[port].is_open = True
        return lines[port]

    monkeypatch.setattr(port_handler, "serial", types.SimpleNamespace(Serial=open_line, EIGHTBITS=serial.EIGHTBITS))
    # the backend checks a port exists before it looks up a calibration: only the fake lines exist
    monkeypatch.setattr("recast_rl.envs.so101.lerobot_backend.port_exists", lambda port: port in lines)
