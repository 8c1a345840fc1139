"""EMV cycle-to-cycle learning (issue 4): SVD ILC core and supervisor node."""
