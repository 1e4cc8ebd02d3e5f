"""Real flights over cflib: wire codec, link, real-time loop, safety and crash-safe flight logs.

cflib is an optional dependency (extra ``hardware``); only :mod:`.link` imports it.
"""
