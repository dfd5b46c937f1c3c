"""Dataset pipeline specs (`<name>.toml`), installed as the package data `trajkit.pipelines`."""
