"""The flight path: everything `companion run` needs to fly, and nothing else (see README.md here).

Imports only numpy, pymavlink, mcap, pyyaml and companion's own pure packages (control, frames,
vo, trajectory, config); never sitl_mock, mavsdk or matplotlib (tests/test_layout.py checks it).
"""
