"""The subcommands of ``comanip`` that belong to no other module."""
