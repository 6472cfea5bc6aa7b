"""One module per application: its :class:`harness.registry.Application` record and its methods
(imported by :func:`harness.registry.load_all`)."""
