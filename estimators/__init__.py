"""Our methods: the generic DMIS/CMIS/SMIS mathematics and one module per application."""
