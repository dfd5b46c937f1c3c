"""Raw dataset formats, one reader module each, and the declarative pipeline that runs a spec."""
