"""``comanip calibrate``: measure the wire's stiffness and natural length and the sensor's bias
with one arm (the other still), on the simulated bench or through the arm's own sensor and stage.

Without ``--sensor`` it runs on the scenario's simulated bench (:class:`comanip.calibrate.SimulatedArm`,
seeded by ``--seed``). With ``--sensor HOST:PORT`` and ``--stage URL`` (or ``--ports-file`` of
``comanip bench``) it drives the arm's Net F/T box and stage controller, with ``comanip agent``'s
options for both (the sensor's scale, mounting and backend; the stage's ``--stage-protocol``
line or ds102, ``--baud``, ``--stage-timeout``, ``--ds102-*``).
The procedure is :func:`comanip.calibrate.calibrate` (docs/calibrate.md).

It prints each value with its uncertainty and the fits' residuals (``--json``: one object,
the keys of :data:`comanip.calibrate.JSON_KEYS`), and with ``--out DIR`` writes
``calibration-ROLE.toml`` (a scenario fragment: ``[wire]`` and ``[sensor] bias_mN``, which
``run``, ``agent``, ``demo`` and ``bench`` take with ``--set-file``) and ``calibration-ROLE.png``
(the fits).

Exit status: 0 measured; 1 the wire could not be measured (one line says why); 2 a bad option,
scenario or ``--out`` (checked before anything moves); 3 the sensor went silent; 5 a stage error.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from comanip.config import ConfigError
from comanip.files import read_json

EXIT_OK, EXIT_FAILED, EXIT_SENSOR, EXIT_STAGE = 0, 1, 3, 5
ROLES = ("leader", "follower")


def add_arguments(p) -> None:
    from comanip.commands._common import add_scenario_arguments
    from comanip.hardware.agent import add_sensor_arguments, add_stage_arguments
    add_scenario_arguments(p, params=False)
    p.add_argument("--role", choices=ROLES, default="follower", help="which arm moves (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write calibration-ROLE.toml (a scenario fragment for --set-file) and calibration-ROLE.png")
    g = p.add_argument_group("the plan (docs/calibrate.md)")
    g.add_argument("--readings", type=int, default=0,
                   help="readings averaged a point (default 0: chosen from the noise read at the start)")
    g.add_argument("--repeats", type=int, default=2, help="passes along and across the wire (default: %(default)s)")
    g.add_argument("--force-fraction", type=float, default=0.5,
                   help="the highest tension, a fraction of max_force (default: %(default)s)")
    g.add_argument("--turn", type=float, default=0.1,
                   help="how far the sideways steps turn the wire (rad; default: %(default)s)")
    g.add_argument("--precision", type=float, default=0.002,
                   help="relative standard deviation aimed at for K and the wire's length (default: %(default)s)")
    h = p.add_argument_group("an arm's own sensor and stage (default: the simulated bench)")
    h.add_argument("--sensor", default=None, metavar="HOST:PORT", help="this arm's Net F/T box (UDP RDT)")
    h.add_argument("--stage", dest="stage_url", default=None, metavar="URL",
                   help="this arm's stage controller: a pyserial URL (/dev/ttyUSB0, socket://HOST:PORT) or "
                        "HOST:PORT (the same as --stage-url)")
    h.add_argument("--ports-file", default=None,
                   help="this arm's sensor and stage from the file `comanip bench --ports-file` wrote")
    add_stage_arguments(p)          # (its DS102 options are a group of their own)
    add_sensor_arguments(h)
    h.add_argument("--sensor-timeout", type=float, default=1.0,
                   help="seconds without a record before stopping (default: %(default)s)")
    h.add_argument("--move-timeout", type=float, default=2.0, help="seconds a move may take (default: %(default)s)")
    h.add_argument("--startup-timeout", type=float, default=5.0, help="seconds to wait for the first record")


def _host_port(flag: str, text: str) -> tuple[str, int]:
    from comanip.hardware import options
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise ConfigError(f"{flag} {text}: expected HOST:PORT")
    try:
        number = int(port)
    except ValueError:
        raise ConfigError(f"{flag} {text}: expected HOST:PORT, the port a whole number") from None
    options.port(flag, number)
    return host, number


def _endpoints(args) -> tuple[tuple[str, int], str] | None:
    """``((sensor host, port), stage URL)`` of the options, or None for the simulated bench."""
    if args.ports_file:
        try:
            ports = read_json(args.ports_file)
            info = ports[args.role]
            sensor = (str(info["sensor"][0]), int(info["sensor"][1]))
            stage = f"socket://{info['stage'][0]}:{int(info['stage'][1])}"
            served = ports.get("stage_protocol", "line")
        except OSError as e:
            raise ConfigError(f"--ports-file {args.ports_file}: {e.strerror or e}") from None
        except (ValueError, KeyError, IndexError, TypeError, AttributeError) as e:
            raise ConfigError(f"--ports-file {args.ports_file}: not a bench's ports file "
                              f"({e.__class__.__name__}: {e})") from None
        if served != args.stage_protocol and args.stage_url is None:
            raise ConfigError(f"--stage-protocol: the bench of --ports-file {args.ports_file} serves its stages "
                              f"as {served!r}, not {args.stage_protocol!r}")
        if args.sensor:
            sensor = _host_port("--sensor", args.sensor)
        if args.stage_url:
            stage = _stage_url(args.stage_url)
        return sensor, stage
    if args.sensor is None and args.stage_url is None:
        return None
    sensor = _host_port("--sensor", args.sensor) if args.sensor is not None else None
    stage = _stage_url(args.stage_url) if args.stage_url is not None else None
    if sensor is None or stage is None:
        raise ConfigError("--sensor and --stage go together (or give --ports-file)")
    return sensor, stage


def _stage_url(text: str) -> str:
    if "://" in text or text.startswith("/"):
        return text
    host, port = _host_port("--stage", text)
    return f"socket://{host}:{port}"


def check_arguments(args):
    """Every option: a one-line ConfigError for a bad one, before anything connects or moves.
    Returns the plan and the endpoints (None: the simulated bench)."""
    from comanip.calibrate import CalibrationPlan
    from comanip.hardware import options
    from comanip.hardware.agent import check_sensor_options, check_stage_options
    options.integer("--readings", args.readings, 0, 100_000)
    options.integer("--repeats", args.repeats, 1, 100)
    options.number("--force-fraction", args.force_fraction, 0, 0.9, low_open=True, unit="(of max_force)")
    options.number("--turn", args.turn, 0, 0.5, low_open=True, unit="rad")
    options.number("--precision", args.precision, 0, 0.5, low_open=True, unit="(relative)")
    plan = CalibrationPlan(readings=args.readings, repeats=args.repeats, force_fraction=args.force_fraction,
                           turn_rad=args.turn, precision=args.precision)
    # The hardware's options are checked on the simulated bench too: a bad one is a mistake
    # there as well, and would be found only on the bench.
    check_sensor_options(args)
    check_stage_options(args)
    options.number("--move-timeout", args.move_timeout, 0, 3600, low_open=True, unit="s")
    options.number("--startup-timeout", args.startup_timeout, 0, 3600, low_open=True, unit="s")
    return plan, _endpoints(args)


def run(args) -> int:
    from comanip.calibrate import CalibrationError, calibrate_scenario
    from comanip.commands._common import scenario_from_args, writable_folder
    scenario = scenario_from_args(args)
    plan, endpoints = check_arguments(args)
    out = writable_folder(args.out) if args.out else None
    seed = args.seed if args.seed is not None else scenario.seed
    if endpoints is None:
        try:
            cal, arm = calibrate_scenario(scenario, args.role, seed, plan)
        except CalibrationError as e:
            print(f"comanip calibrate: {e}", file=sys.stderr)
            return EXIT_FAILED
    else:
        code, cal = _on_hardware(args, scenario, plan, endpoints)
        if cal is None:
            return code
    result = cal.to_dict()
    paths = {}
    if out is not None:
        from comanip.files import write_text
        stem = f"calibration-{args.role}"
        paths["fragment"] = str(write_text(out / f"{stem}.toml", cal.fragment()))
        import matplotlib.pyplot as plt
        fig = cal.plot(out / f"{stem}.png")
        plt.close(fig)
        paths["figure"] = str(out / f"{stem}.png")
        result.update(paths)
    if args.json:
        print(json.dumps(result))
        return EXIT_OK
    where = (f"simulated bench, seed {cal.source.get('seed')}" if endpoints is None
             else f"sensor {endpoints[0][0]}:{endpoints[0][1]}, stage {endpoints[1]}")
    print(f"calibrate: scenario {scenario.name}, the {args.role} arm moving ({where})")
    print(cal.summary())
    if endpoints is None:
        w, b = scenario.wire, scenario.sensor.bias_mN
        print(f"  the bench's truth: stiffness {w.stiffness:g} mN/um, natural length {w.natural_length:g} um, "
              f"bias [{', '.join(f'{v:g}' for v in b)}] mN; true peak force {cal.source['true_peak_force_mN']:.1f} mN")
    if paths:
        print(f"  wrote {paths['fragment']} (use it with --set-file) and {paths['figure']}")
    return EXIT_OK


def _on_hardware(args, scenario, plan, endpoints):
    """Calibrate through the arm's own sensor and stage: ``(exit code, Calibration or None)``."""
    from comanip.calibrate import CalibrationError, SensorStageArm, calibrate_scenario
    from comanip.hardware.agent import make_sensor, make_stage, sensor_to_stage
    from comanip.hardware.netft import SensorTimeout
    from comanip.hardware.stage import StageError
    (host, port), url = endpoints
    who = f"comanip calibrate {args.role}"
    rotation = sensor_to_stage(args)
    try:
        sensor = make_sensor(args, host, port)
    except (ValueError, OSError) as e:
        print(f"{who}: sensor {host}:{port}: {e}", file=sys.stderr)
        return EXIT_SENSOR, None
    try:
        stage = make_stage(args, url, scenario)
    except ImportError as e:
        sensor.close()
        print(f"{who}: {e}", file=sys.stderr)
        return 2, None
    except (StageError, OSError, ValueError) as e:      # serial.SerialException is an OSError
        sensor.close()
        print(f"{who}: stage {url}: {e}", file=sys.stderr)
        return EXIT_STAGE, None
    with sensor, stage:
        arm = SensorStageArm(sensor, stage, sensor_to_stage=rotation, sensor_timeout_s=args.sensor_timeout,
                             move_timeout_s=args.move_timeout, axis_by_axis=args.stage_protocol == "ds102")
        try:
            sensor.start()
            sensor.read(args.startup_timeout)
            cal, _ = calibrate_scenario(scenario, args.role, plan=plan, arm=arm)
        except SensorTimeout as e:
            _stop(stage)
            print(f"{who}: sensor_timeout: {e}", file=sys.stderr)
            return EXIT_SENSOR, None
        except StageError as e:
            _stop(stage)
            print(f"{who}: stage_error: {e}", file=sys.stderr)
            return EXIT_STAGE, None
        except CalibrationError as e:
            print(f"{who}: {e}", file=sys.stderr)
            return EXIT_FAILED, None
        except BaseException:
            _stop(stage)
            raise
    cal.source.update(sensor=f"{host}:{port}", stage=url)
    return EXIT_OK, cal


def _stop(stage) -> None:
    try:
        stage.stop()
    except Exception as e:       # the stage may be gone; nothing else to do
        print(f"comanip calibrate: STOP failed: {e}", file=sys.stderr)
