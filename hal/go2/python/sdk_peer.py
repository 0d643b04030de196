#!/usr/bin/env python3
"""An independent unitree_sdk2 peer for doggy-go2's interoperability test.

Uses Cyclone's own Python binding (PyPI `cyclonedds`, whose wheel bundles its own libddsc)
with the IDL types written here from shared/facts/go2.md §5 — nothing is shared with the
Rust side but the facts. It plays the robot:

- publishes `rt/lowstate` (LowState_) at ~500 Hz with known values: motor k (SDK order) at
  q = 0.01·(k+1), dq = −0.1·(k+1), tau_est = 0.5·(k+1); tick in ms; foot_force k·10+1;
  remote keys 0x0204; CRC computed by this file's own CRC code;
- takes `rt/lowcmd` (LowCmd_), rebuilds the C in-memory image with `struct`, checks the CRC
  with its own code and the fields the SDK requires;
- serves the motion switcher (`rt/api/motion_switcher/request` → `.../response`, Request_ /
  Response_ written here from the SDK's IDL field lists): it starts in sport mode `normal`,
  answers CheckMode (1001) with `{"form": "0", "name": ...}` and drops the mode on ReleaseMode
  (1003); LowCmds that arrive while the mode is still on are counted as a protocol error;
- after `--count` LowCmds (or `--timeout` s) prints one JSON line with what it saw.

Usage: sdk_peer.py --domain N [--interface lo] [--count 100] [--timeout 20]
"""

import argparse
import json
import os
import struct
import sys
import time
from dataclasses import dataclass


def cyclone_xml(interface):
    # The same discovery set-up the Rust side uses on lo: unicast to 127.0.0.1.
    if interface == "lo":
        return (
            '<CycloneDDS><Domain id="any"><General><Interfaces>'
            f'<NetworkInterface name="{interface}"/></Interfaces>'
            "<AllowMulticast>false</AllowMulticast></General>"
            "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
            "<MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>"
            '<Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
            "</Domain></CycloneDDS>"
        )
    return (
        '<CycloneDDS><Domain id="any"><General><Interfaces>'
        f'<NetworkInterface name="{interface}"/></Interfaces></General>'
        "</Domain></CycloneDDS>"
    )


# ---- CRC: the SDK's loop, word by word, MSB first (independent of the Rust code) ----
POLY = 0x04C11DB7


def sdk_crc(words):
    crc = 0xFFFFFFFF
    for data in words:
        xbit = 1 << 31
        for _ in range(32):
            if crc & 0x80000000:
                crc = ((crc << 1) & 0xFFFFFFFF) ^ POLY
            else:
                crc = (crc << 1) & 0xFFFFFFFF
            if data & xbit:
                crc ^= POLY
            xbit >>= 1
    return crc


def image_crc(image):
    n = len(image) // 4 - 1
    return sdk_crc(struct.unpack(f"<{n}I", image[: 4 * n]))



# ---- C images with natural alignment (explicit pad bytes "x") ----
MOTOR_CMD = "<B3x5f3I"  # 36
LOW_CMD_HEAD = "<2BBB2I2IH2x"  # 24
LOW_CMD_TAIL = "<B3B40B12B2BBxII"  # bms_cmd 4, remote 40, led 12, fan 2, gpio, pad, reserve, crc
IMU = "<4f3f3f3fB3x"  # 56
MOTOR_STATE = "<B3x7fB3xI2I"  # 48
BMS_STATE = "<BBBBiH2B2B15H"  # 44
LOW_STATE_TAIL = "<4h4hI40BB3xfBB2xff4HII"

assert struct.calcsize(MOTOR_CMD) == 36
assert struct.calcsize(LOW_CMD_HEAD) + 20 * 36 + struct.calcsize(LOW_CMD_TAIL) == 812
assert (
    24 + struct.calcsize(IMU) + 20 * struct.calcsize(MOTOR_STATE) + struct.calcsize(BMS_STATE)
    + struct.calcsize(LOW_STATE_TAIL) == 1180
)


def lowcmd_image(c):
    b = struct.pack(LOW_CMD_HEAD, *c.head, c.level_flag, c.frame_reserve, *c.sn, *c.version, c.bandwidth)
    for m in c.motor_cmd:
        b += struct.pack(MOTOR_CMD, m.mode, m.q, m.dq, m.tau, m.kp, m.kd, *m.reserve)
    b += struct.pack(
        LOW_CMD_TAIL, c.bms_cmd.off, *c.bms_cmd.reserve, *c.wireless_remote, *c.led, *c.fan,
        c.gpio, c.reserve, c.crc,
    )
    return b


def lowstate_image(s):
    b = struct.pack(LOW_CMD_HEAD, *s.head, s.level_flag, s.frame_reserve, *s.sn, *s.version, s.bandwidth)
    i = s.imu_state
    b += struct.pack(IMU, *i.quaternion, *i.gyroscope, *i.accelerometer, *i.rpy, i.temperature)
    for m in s.motor_state:
        b += struct.pack(
            MOTOR_STATE, m.mode, m.q, m.dq, m.ddq, m.tau_est, m.q_raw, m.dq_raw, m.ddq_raw,
            m.temperature, m.lost, *m.reserve,
        )
    t = s.bms_state
    b += struct.pack(
        BMS_STATE, t.version_high, t.version_low, t.status, t.soc, t.current, t.cycle, *t.bq_ntc,
        *t.mcu_ntc, *t.cell_vol,
    )
    b += struct.pack(
        LOW_STATE_TAIL, *s.foot_force, *s.foot_force_est, s.tick, *s.wireless_remote, s.bit_flag,
        s.adc_reel, s.temperature_ntc1, s.temperature_ntc2, s.power_v, s.power_a, *s.fan_frequency,
        s.reserve, s.crc,
    )
    return b


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--interface", default="lo")
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args()
    os.environ["CYCLONEDDS_URI"] = cyclone_xml(args.interface)

    # Imported after CYCLONEDDS_URI is set.
    import cyclonedds.idl.annotations as annotate
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import (
        array, float32, int16, int32, int64, sequence, uint8, uint16, uint32,
    )
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    @dataclass
    @annotate.final
    class MotorCmd_(IdlStruct, typename="unitree_go.msg.dds_.MotorCmd_"):
        mode: uint8
        q: float32
        dq: float32
        tau: float32
        kp: float32
        kd: float32
        reserve: array[uint32, 3]

    @dataclass
    @annotate.final
    class BmsCmd_(IdlStruct, typename="unitree_go.msg.dds_.BmsCmd_"):
        off: uint8
        reserve: array[uint8, 3]

    @dataclass
    @annotate.final
    class LowCmd_(IdlStruct, typename="unitree_go.msg.dds_.LowCmd_"):
        head: array[uint8, 2]
        level_flag: uint8
        frame_reserve: uint8
        sn: array[uint32, 2]
        version: array[uint32, 2]
        bandwidth: uint16
        motor_cmd: array[MotorCmd_, 20]
        bms_cmd: BmsCmd_
        wireless_remote: array[uint8, 40]
        led: array[uint8, 12]
        fan: array[uint8, 2]
        gpio: uint8
        reserve: uint32
        crc: uint32

    @dataclass
    @annotate.final
    class IMUState_(IdlStruct, typename="unitree_go.msg.dds_.IMUState_"):
        quaternion: array[float32, 4]
        gyroscope: array[float32, 3]
        accelerometer: array[float32, 3]
        rpy: array[float32, 3]
        temperature: uint8

    @dataclass
    @annotate.final
    class MotorState_(IdlStruct, typename="unitree_go.msg.dds_.MotorState_"):
        mode: uint8
        q: float32
        dq: float32
        ddq: float32
        tau_est: float32
        q_raw: float32
        dq_raw: float32
        ddq_raw: float32
        temperature: uint8
        lost: uint32
        reserve: array[uint32, 2]

    @dataclass
    @annotate.final
    class BmsState_(IdlStruct, typename="unitree_go.msg.dds_.BmsState_"):
        version_high: uint8
        version_low: uint8
        status: uint8
        soc: uint8
        current: int32
        cycle: uint16
        bq_ntc: array[uint8, 2]
        mcu_ntc: array[uint8, 2]
        cell_vol: array[uint16, 15]

    @dataclass
    @annotate.final
    class LowState_(IdlStruct, typename="unitree_go.msg.dds_.LowState_"):
        head: array[uint8, 2]
        level_flag: uint8
        frame_reserve: uint8
        sn: array[uint32, 2]
        version: array[uint32, 2]
        bandwidth: uint16
        imu_state: IMUState_
        motor_state: array[MotorState_, 20]
        bms_state: BmsState_
        foot_force: array[int16, 4]
        foot_force_est: array[int16, 4]
        tick: uint32
        wireless_remote: array[uint8, 40]
        bit_flag: uint8
        adc_reel: float32
        temperature_ntc1: uint8
        temperature_ntc2: uint8
        power_v: float32
        power_a: float32
        fan_frequency: array[uint16, 4]
        reserve: uint32
        crc: uint32

    @dataclass
    @annotate.final
    class RequestIdentity_(IdlStruct, typename="unitree_api.msg.dds_.RequestIdentity_"):
        id: int64
        api_id: int64

    @dataclass
    @annotate.final
    class RequestLease_(IdlStruct, typename="unitree_api.msg.dds_.RequestLease_"):
        id: int64

    @dataclass
    @annotate.final
    class RequestPolicy_(IdlStruct, typename="unitree_api.msg.dds_.RequestPolicy_"):
        priority: int32
        noreply: bool

    @dataclass
    @annotate.final
    class RequestHeader_(IdlStruct, typename="unitree_api.msg.dds_.RequestHeader_"):
        identity: RequestIdentity_
        lease: RequestLease_
        policy: RequestPolicy_

    @dataclass
    @annotate.final
    class Request_(IdlStruct, typename="unitree_api.msg.dds_.Request_"):
        header: RequestHeader_
        parameter: str
        binary: sequence[uint8]

    @dataclass
    @annotate.final
    class ResponseStatus_(IdlStruct, typename="unitree_api.msg.dds_.ResponseStatus_"):
        code: int32

    @dataclass
    @annotate.final
    class ResponseHeader_(IdlStruct, typename="unitree_api.msg.dds_.ResponseHeader_"):
        identity: RequestIdentity_
        status: ResponseStatus_

    @dataclass
    @annotate.final
    class Response_(IdlStruct, typename="unitree_api.msg.dds_.Response_"):
        header: ResponseHeader_
        data: str
        binary: sequence[uint8]

    dp = DomainParticipant(args.domain)
    ms_requests = DataReader(
        dp,
        Topic(dp, "rt/api/motion_switcher/request", Request_),
        qos=Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(16)),
    )
    ms_responses = DataWriter(dp, Topic(dp, "rt/api/motion_switcher/response", Response_))
    mode = "normal"
    reader = DataReader(
        dp,
        Topic(dp, "rt/lowcmd", LowCmd_),
        qos=Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(32)),
    )
    writer = DataWriter(dp, Topic(dp, "rt/lowstate", LowState_))

    def motor_state(k):
        if k >= 12:
            return MotorState_(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, [0, 0])
        v = float(k + 1)
        return MotorState_(1, 0.01 * v, -0.1 * v, 0.0, 0.5 * v, 0.0, 0.0, 0.0, 30, 0, [0, 0])

    remote = [0] * 40
    remote[2], remote[3] = 0x04, 0x02  # Start (bit 2) and B (bit 9)
    state = LowState_(
        head=[0xFE, 0xEF], level_flag=0xFF, frame_reserve=0, sn=[0, 0], version=[0, 0],
        bandwidth=0,
        imu_state=IMUState_([1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 0.3], [0.0, 0.0, 9.81], [0.0, 0.0, 0.0], 25),
        motor_state=[motor_state(k) for k in range(20)],
        bms_state=BmsState_(0, 0, 0, 90, 0, 0, [0, 0], [0, 0], [0] * 15),
        foot_force=[1, 11, 21, 31], foot_force_est=[0, 0, 0, 0], tick=0,
        wireless_remote=remote, bit_flag=0, adc_reel=0.0, temperature_ntc1=0,
        temperature_ntc2=0, power_v=28.5, power_a=1.0, fan_frequency=[0, 0, 0, 0], reserve=0,
        crc=0,
    )

    seen = {"lowcmd_received": 0, "crc_ok": 0, "crc_bad": 0, "head_ok": 0, "mode_servo_ok": 0,
            "stopped_12_19_ok": 0, "reserve_increasing": True, "lowstate_sent": 0,
            "ms_check_mode": 0, "ms_release_mode": 0, "ms_other": 0,
            "lowcmd_while_sport_mode": 0}
    last_reserve = None
    first = None
    t0 = time.monotonic()
    period = 0.002
    next_t = t0
    while time.monotonic() - t0 < args.timeout and seen["lowcmd_received"] < args.count:
        state.tick = int((time.monotonic() - t0) * 1000) & 0xFFFFFFFF
        state.crc = 0
        state.crc = image_crc(lowstate_image(state))
        writer.write(state)
        seen["lowstate_sent"] += 1
        for r in ms_requests.take(N=16):
            if not isinstance(r, Request_):
                continue
            api = r.header.identity.api_id
            data, code = "", 0
            if api == 1001:
                seen["ms_check_mode"] += 1
                data = json.dumps({"form": "0", "name": mode})
            elif api == 1003:
                seen["ms_release_mode"] += 1
                mode = ""
            else:
                seen["ms_other"] += 1
                code = 3203
            ms_responses.write(Response_(
                header=ResponseHeader_(
                    identity=RequestIdentity_(r.header.identity.id, api),
                    status=ResponseStatus_(code),
                ),
                data=data,
                binary=[],
            ))
        for c in reader.take(N=32):
            if not isinstance(c, LowCmd_):
                continue
            if mode:
                seen["lowcmd_while_sport_mode"] += 1
            seen["lowcmd_received"] += 1
            img = lowcmd_image(c)
            if image_crc(img) == c.crc:
                seen["crc_ok"] += 1
            else:
                seen["crc_bad"] += 1
            if list(c.head) == [0xFE, 0xEF] and c.level_flag == 0xFF:
                seen["head_ok"] += 1
            if all(m.mode == 1 for m in c.motor_cmd[:12]):
                seen["mode_servo_ok"] += 1
            if all(
                m.mode == 1 and abs(m.q - 2.146e9) < 1e3 and m.dq == 16000.0 and m.kp == 0.0
                and m.kd == 0.0 and m.tau == 0.0
                for m in c.motor_cmd[12:]
            ):
                seen["stopped_12_19_ok"] += 1
            if last_reserve is not None and c.reserve <= last_reserve:
                seen["reserve_increasing"] = False
            last_reserve = c.reserve
            if first is None:
                first = {
                    "kp": [m.kp for m in c.motor_cmd[:12]],
                    "kd": [m.kd for m in c.motor_cmd[:12]],
                    "tau": [m.tau for m in c.motor_cmd[:12]],
                    "q0": c.motor_cmd[0].q,
                    "image_len": len(img),
                }
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    seen["first"] = first
    print(json.dumps(seen), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
