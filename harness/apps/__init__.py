"""Method registrations, one module per application (imported by harness.registry)."""
