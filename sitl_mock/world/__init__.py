"""The one simulated world: rigid-body plant, scenarios and disturbances, the PX4-like inner loop,
and the offline closed-loop simulator. `companion sim`, the robustness sweep and the MAVLink mock
(`sitl_mock.vehicle`) all wrap it (see README.md here)."""
