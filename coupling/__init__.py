"""Scene configuration, OpenFOAM environment and runner, exchange protocol, coupled driver, CLI."""
