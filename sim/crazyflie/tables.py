"""The log variables and parameters a simulated Crazyflie publishes (names as in the firmware).

Only what a ground station and cflib's connect sequence need, plus a ``sim`` log group that a real
Crazyflie does not have (counters for benches and tests; harmless to a client that ignores it).

Frames and units follow the firmware: ``stateEstimate.*`` in the Crazyflie world frame (x forward,
y left, z up: ENU-like; the simulator's world is ENU, so they coincide), metres and m/s;
``stabilizer.roll/pitch/yaw`` in degrees; ``pm.vbat`` in volts.
"""

from __future__ import annotations

from sim.crazyflie.toc import Toc

__all__ = ["log_toc", "param_toc"]

F, U8, U16, U32, I8 = "float", "uint8_t", "uint16_t", "uint32_t", "int8_t"

_LOG_SPECS: list[tuple[str, str, str, bool, float]] = [
    ("stateEstimate", "x", F, True, 0.0),
    ("stateEstimate", "y", F, True, 0.0),
    ("stateEstimate", "z", F, True, 0.0),
    ("stateEstimate", "vx", F, True, 0.0),
    ("stateEstimate", "vy", F, True, 0.0),
    ("stateEstimate", "vz", F, True, 0.0),
    ("stateEstimate", "ax", F, True, 0.0),
    ("stateEstimate", "ay", F, True, 0.0),
    ("stateEstimate", "az", F, True, 0.0),
    ("stateEstimate", "roll", F, True, 0.0),
    ("stateEstimate", "pitch", F, True, 0.0),
    ("stateEstimate", "yaw", F, True, 0.0),
    ("stabilizer", "roll", F, True, 0.0),
    ("stabilizer", "pitch", F, True, 0.0),
    ("stabilizer", "yaw", F, True, 0.0),
    ("stabilizer", "thrust", F, True, 0.0),
    ("pm", "vbat", F, True, 0.0),
    ("pm", "vbatMV", U16, True, 0.0),
    ("pm", "state", I8, True, 0.0),
    ("pm", "batteryLevel", U8, True, 0.0),
    ("supervisor", "info", U16, True, 0.0),
    ("sys", "canfly", U8, True, 0.0),
    ("sys", "isFlying", U8, True, 0.0),
    ("sys", "isTumbled", U8, True, 0.0),
    ("radio", "rssi", U8, True, 0.0),
    ("sim", "setpoints", U32, True, 0.0),  # generic/legacy set points accepted
    ("sim", "packetsIn", U32, True, 0.0),  # CRTP packets received (all ports)
    ("sim", "wdtLevel", U16, True, 0.0),  # times the 500 ms watchdog levelled the vehicle out
    ("sim", "wdtCut", U16, True, 0.0),  # times the 2 s watchdog cut the motors
]

_PARAM_SPECS: list[tuple[str, str, str, bool, float]] = [
    ("commander", "enHighLevel", U8, False, 0.0),  # deprecated in the firmware: no effect
    ("stabilizer", "estimator", U8, False, 2.0),  # 2 = Kalman
    ("stabilizer", "controller", U8, False, 1.0),  # 1 = PID
    ("stabilizer", "stop", U8, False, 0.0),  # nonzero: emergency stop (supervisor locks)
    ("kalman", "resetEstimation", U8, False, 0.0),  # firmware clears it after the reset
    ("locSrv", "extPosStdDev", F, False, 0.01),
    ("locSrv", "extQuatStdDev", F, False, 4.5e-3),
    ("hlCommander", "vtoff", F, False, 0.5),
    ("hlCommander", "vland", F, False, 0.5),
    ("pm", "lowVoltage", F, False, 3.2),
    ("pm", "criticalLowVoltage", F, False, 3.0),
    ("supervisor", "infdmp", U8, False, 0.0),
    ("system", "arm", I8, False, 0.0),
    ("firmware", "revision0", U32, True, 0x51A0C0DE),
    ("firmware", "revision1", U16, True, 0.0),
    ("firmware", "modified", U8, True, 0.0),
    ("cpu", "flash", U16, True, 1024.0),
]


def log_toc() -> Toc:
    return Toc("log", _LOG_SPECS)


def param_toc() -> Toc:
    return Toc("param", _PARAM_SPECS)
