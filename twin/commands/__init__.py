"""One module per ``twin`` subcommand (see ``twin.cli.COMMANDS``)."""
