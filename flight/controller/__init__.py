"""The Crazyflie's cascaded PID controller: position → velocity → attitude → rate."""
