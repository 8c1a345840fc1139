"""EMV testbench bringup: configurations, recording, replay, analysis."""
