"""EMV plant side: actuator models, simulator, sensors and the plant node."""
