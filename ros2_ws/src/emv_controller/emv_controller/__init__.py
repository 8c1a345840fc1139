"""EMV inner-loop controllers (issue 3) and the open-loop test client of the plant."""
