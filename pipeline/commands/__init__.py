"""One module per `seafloor` subcommand (NAME, HELP, add_arguments, run)."""
