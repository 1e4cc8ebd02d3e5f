# Simulated Crazyflie 2.x: the schema's defaults (every physical parameter with its source:
# sim.config.SimConfig), its angle limit the vehicle's. Hydra group `sim`. Frames: body x
# forward, y left, z up; motors M1 FR, M2 BR, M3 BL, M4 FL.
# Load with `sim.config.SimConfig(**OmegaConf.to_container(cfg))` or as the structured schema of
# group `sim`.
defaults:
  - base_sim
  - _self_

max_angle_deg: ${vehicle.angle_limit_deg}
