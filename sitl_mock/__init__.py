"""Lightweight mock vehicles, each a real MAVLink 2 endpoint.

Layers, innermost first (functional core, thin shell):

- `sitl_mock.vehicle`: the pure model, `step(state, params, dt)` over a frozen
  state (kinematics, modes, mission execution, battery/range, fault effects);
- `sitl_mock.telemetry`: state -> MAVLink messages, and the table of how faults
  appear in telemetry;
- `sitl_mock.mission`: the vehicle side of the mission protocol, sans-IO, with
  PX4's rules (`sitl_mock.ap_mission`: ArduPilot's);
- `sitl_mock.core`: `VehicleCore`, one vehicle on the wire: bytes and simulated
  time in, frames and the next timer out (commands, streams, signing, faults),
  as PX4, or as ArduPilot Copter with `VehicleConfig(autopilot="ardupilot")`
  (`sitl_mock.ardupilot.CopterCore`);
- `sitl_mock.adapter`: `Fleet`, many vehicles on asyncio UDP sockets in one
  process (PX4 SITL port layout, speed-up, .tlog);
- `sitl_mock.bench`: CPU of a fleet. (`uav-replan mock` is `gcs_bridge.cli.mock`.)
"""
