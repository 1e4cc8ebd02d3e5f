"""Real flights over cflib: link, real-time loop, safety and crash-safe flight logs.

The wire codec is :mod:`sim.packets` (the vehicle's interface); :mod:`.sim_server` starts the
simulated Crazyflie and connects to it.

cflib is an optional dependency (extra ``hardware``); only :mod:`.link` imports it.
"""
