"""The bundled SITL: fixed-wing unicycles, a tracking autopilot, MAVLink 2 over UDP/TCP.

Start one from Python with :class:`sim.server.SitlServer` / :func:`sim.server.run_sitl`,
or from the shell with ``companion sitl`` (:mod:`sim.cli`).
"""

__all__: list[str] = []
