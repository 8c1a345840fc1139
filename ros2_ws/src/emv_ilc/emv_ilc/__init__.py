"""EMV cycle-to-cycle learning: SVD ILC core and supervisor node."""
