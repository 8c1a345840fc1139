"""What the whole EMV graph shares: the wire contract, the fast lock-step transport, node tools, diagnostics, the readiness handshake, parameter checks and domain ids."""
