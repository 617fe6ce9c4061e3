"""``comanip sensor``: look at one Net F/T sensor before a run: its rate, its reading at rest
and the noise of that reading, the number a scenario's ``sensor.noise_mN`` wants.

It reads the newest record ``--rate`` times a second for ``--seconds`` (as an agent does at
its planning rate), after an optional software bias (``--bias``: do it with the wire slack),
and prints the mean and standard deviation per axis (mN), the box's record rate and what the
client dropped. The sensor options are the agent's (``--calibration``, ``--counts-per-force``,
``--force-unit``, ``--sensor-rotation``, ``--invert-force``).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

__all__ = ["add_arguments", "run", "measure"]


def add_arguments(p) -> None:
    p.add_argument("--host", default="127.0.0.1", help="the Net F/T box (default: %(default)s)")
    p.add_argument("--port", type=int, default=None, help="its RDT port (default: 49152, or --ports-file's)")
    p.add_argument("--ports-file", default=None, help="the simulated bench's ports file (with --role)")
    p.add_argument("--role", choices=("leader", "follower"), default="follower",
                   help="which arm's sensor in --ports-file (default: %(default)s)")
    p.add_argument("--seconds", type=float, default=2.0, help="how long to read (default: %(default)s)")
    p.add_argument("--rate", type=float, default=100.0, help="readings per second (default: %(default)s)")
    p.add_argument("--bias", action="store_true", help="tare the sensor first (with the wire slack)")
    from comanip.hardware.agent import add_sensor_arguments
    add_sensor_arguments(p)
    p.add_argument("--sensor-timeout", type=float, default=0.5, help="seconds without a record before giving up")
    p.add_argument("--json", action="store_true", help="print the result as one JSON line only")


def measure(sensor, seconds: float = 2.0, rate_hz: float = 100.0, rotation=None) -> dict:
    """Read ``sensor`` (a started client) ``rate_hz`` times a second for ``seconds``: the mean
    and standard deviation per axis of the force (mN), in the stage's axes when ``rotation``
    (3 x 3) is given, and the counts of readings, faulty readings and the client's stats."""
    period = 1.0 / float(rate_hz)
    forces, faulty = [], 0
    next_t = time.monotonic()
    end = next_t + float(seconds)
    while next_t < end:
        reading = sensor.read()
        if reading.ok and np.isfinite(reading.force_mN).all():
            forces.append(np.asarray(reading.force_mN, float))
        else:
            faulty += 1
        next_t += period
        time.sleep(max(next_t - time.monotonic(), 0.0))
    f = np.array(forces).reshape(-1, 3)
    if rotation is not None:
        f = f @ np.asarray(rotation, float).T
    st = sensor.stats
    std = f.std(axis=0, ddof=1) if len(f) > 1 else np.full(3, np.nan)
    return {"readings": int(len(f)), "faulty_readings": int(faulty),
            "mean_mN": [round(float(x), 4) for x in (f.mean(axis=0) if len(f) else np.full(3, np.nan))],
            "std_mN": [round(float(x), 4) for x in std],
            "noise_mN": round(float(np.mean(std)), 4),
            "box_rate_hz": round(float(st.rate_hz), 1), "lost": st.lost, "out_of_order": st.out_of_order,
            "malformed": st.malformed}


def run(args) -> int:
    from pathlib import Path

    from comanip.config import ConfigError
    from comanip.files import read_json
    from comanip.hardware import options
    from comanip.hardware.agent import check_sensor_options, make_sensor, sensor_to_stage
    from comanip.hardware.netft import RDT_PORT, SensorTimeout
    options.number("--seconds", args.seconds, 0, 86_400, low_open=True, unit="s")
    options.number("--rate", args.rate, 0, 10_000, low_open=True, unit="Hz")
    options.port("--port", args.port)
    options.connect_host("--host", args.host)
    check_sensor_options(args)
    host, port = args.host, args.port
    if args.ports_file:
        try:
            info = read_json(args.ports_file)[args.role]["sensor"]
            host, port = info[0], port or int(info[1])
        except OSError as e:
            raise ConfigError(f"--ports-file {args.ports_file}: {e.strerror or e}") from None
        except (ValueError, KeyError, IndexError, TypeError) as e:
            raise ConfigError(f"--ports-file {args.ports_file}: not a bench's ports file "
                              f"({e.__class__.__name__}: {e})") from None
    port = RDT_PORT if port is None else port
    try:
        sensor = make_sensor(args, host, port)
    except (ValueError, OSError) as e:
        print(f"comanip sensor: calibration: {e}", file=sys.stderr)
        return 2
    with sensor:
        sensor.start()
        try:
            sensor.read(args.sensor_timeout)
            if args.bias:
                sensor.bias()
                time.sleep(0.05)            # records in flight are not biased yet
                sensor.read(args.sensor_timeout)
            out = measure(sensor, args.seconds, args.rate, sensor_to_stage(args))
        except SensorTimeout as e:
            print(f"comanip sensor: {e}", file=sys.stderr)
            return 3
    out = {"host": host, "port": port, "biased": bool(args.bias), **out}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"Net F/T {host}:{port}: {out['readings']} readings in {args.seconds:g} s at {args.rate:g} Hz "
          f"(box streams {out['box_rate_hz']} records/s; lost {out['lost']}, out of order {out['out_of_order']}, "
          f"malformed {out['malformed']}, faulty readings {out['faulty_readings']})")
    print(f"  mean force  {out['mean_mN']} mN" + (" (after bias)" if args.bias else ""))
    print(f"  std         {out['std_mN']} mN per axis")
    print(f"  for the scenario: sensor.noise_mN = {out['noise_mN']} (the mean of the three, at rest)")
    return 0
