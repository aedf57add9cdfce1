#!/usr/bin/env python3
"""Subscribe to poise/<instance>/state with the iceoryx2 Python bindings (the 0.10 wheel)
and print --count samples as CSV lines, then exit.

The payload is a ctypes mirror of poise-ipc's StateSample: same fields, offsets, size and
alignment, and the same iceoryx2 type name, so this process opens the daemon's service
as any Rust subscriber does. The service has no user header; a second, event service
(poise/<instance>/state-event) is notified once per tick, so we sleep on it instead of
polling.

    pip install iceoryx2==0.10.0
    python3 examples/python-subscriber/subscriber.py --instance default --count 20

--ipc-prefix/--ipc-root reach a daemon on a private iceoryx2 configuration (tests).
--layout prints the mirror's layout as JSON and exits (a test compares it with Rust's).
"""

import argparse
import ctypes
import json
import sys
import time

STATE_FLAG_ARMED = 1 << 0


class StateSample(ctypes.Structure):
    """Mirror of poise_ipc::StateSample (ipc/src/payload.rs), 184 bytes, aligned to 8."""

    _fields_ = [
        ("tick", ctypes.c_uint64),
        ("time_ns", ctypes.c_uint64),
        ("x", ctypes.c_double * 4),  # phi, theta, phi_dot, theta_dot [rad, rad/s]
        ("x_true", ctypes.c_double * 4),  # the simulation's true state; NaN on hardware
        ("r_rad", ctypes.c_double),
        ("u_v", ctypes.c_double),
        ("u_raw_v", ctypes.c_double),
        ("gain_id", ctypes.c_uint64),
        ("controller_id", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("wake_latency_ns", ctypes.c_int64),
        ("compute_ns", ctypes.c_uint32),
        ("_pad0", ctypes.c_uint32),
        ("excitation_v", ctypes.c_double),
        # The raw measurement x was made from (the robot's SENSOR frame, or the simulated one).
        ("enc_counts", ctypes.c_int32 * 2),  # encoder counts, left and right, wrapping
        ("gyro_radps", ctypes.c_double),  # gyro pitch rate, bias and noise included
        ("accel_lsb", ctypes.c_int16 * 2),  # accelerometer x, z [LSB, 0.061 mg]
        ("board_time_us", ctypes.c_uint32),  # board time of the measurement, wrapping
        # What the controller reported of its step (NaN when it does not report).
        ("u_fb_v", ctypes.c_double),  # output before compensation, excitation, limits [V]
        ("x_int", ctypes.c_double),  # integral state x5 it used [rad s]; NaN without one
    ]

    @staticmethod
    def type_name() -> str:
        # iceoryx2 matches a service's payload by this name, size and alignment.
        return "poise::StateSample::v3"


def layout() -> dict:
    return {
        "type_name": StateSample.type_name(),
        "size": ctypes.sizeof(StateSample),
        "align": ctypes.alignment(StateSample),
        "offsets": {name: getattr(StateSample, name).offset for name, _ in StateSample._fields_},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instance", default="default")
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--timeout-s", type=float, default=10.0)
    ap.add_argument("--ipc-prefix")
    ap.add_argument("--ipc-root")
    ap.add_argument("--layout", action="store_true")
    args = ap.parse_args()
    if args.layout:
        print(json.dumps(layout()))
        return 0

    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    builder = iox2.NodeBuilder.new().name(iox2.NodeName.new("python-subscriber"))
    if args.ipc_prefix or args.ipc_root:
        if not (args.ipc_prefix and args.ipc_root):
            ap.error("--ipc-prefix and --ipc-root go together")
        config = iox2.config.default()
        config.global_cfg.prefix = iox2.FileName.new(args.ipc_prefix)
        config.global_cfg.root_path = iox2.Path.new(args.ipc_root)
        builder = builder.config(config)
    node = builder.create(iox2.ServiceType.Ipc)

    name = f"poise/{args.instance}/state"
    deadline = time.monotonic() + args.timeout_s
    while True:  # the daemon creates the service; wait for it
        try:
            service = (
                node.service_builder(iox2.ServiceName.new(name))
                .publish_subscribe(StateSample)
                .open()
            )
            break
        except iox2.PublishSubscribeOpenError as e:
            if time.monotonic() > deadline:
                print(f"subscriber.py: cannot open {name}: {e}", file=sys.stderr)
                return 1
            time.sleep(0.05)
    subscriber = service.subscriber_builder().create()
    event = node.service_builder(iox2.ServiceName.new(name + "-event")).event().open()
    listener = event.listener_builder().create()

    print("tick,time_ns,phi_rad,theta_rad,u_v,gain_id,armed")
    printed = 0
    while printed < args.count:
        if time.monotonic() > deadline:
            print(f"subscriber.py: only {printed} of {args.count} samples", file=sys.stderr)
            return 1
        listener.timed_wait(iox2.Duration.from_millis(100))
        while printed < args.count:
            sample = subscriber.receive()
            if sample is None:
                break
            s = sample.payload().contents
            print(
                f"{s.tick},{s.time_ns},{s.x[0]:.6f},{s.x[1]:.6f},{s.u_v:.4f},{s.gain_id},"
                f"{'true' if s.flags & STATE_FLAG_ARMED else 'false'}"
            )
            printed += 1
            sample.delete()
    return 0


if __name__ == "__main__":
    sys.exit(main())
