"""User commands: ``adl-slew`` (cli), comparison from recordings, the sweep, the contract doc."""
