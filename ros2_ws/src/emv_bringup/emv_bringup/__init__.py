"""EMV testbench bringup (issue 5): configurations, recording, replay, analysis."""
