"""Model configs (`<name>.toml`) and model cards (`<name>.md`), installed as the package data `trajkit.zoo`."""
