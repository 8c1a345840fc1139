"""EMV inner-loop controllers and the open-loop test client of the plant."""
