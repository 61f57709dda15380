"""The bundled MAVLink vehicle simulator (an ArduPilot stand-in): physics, services, server."""
