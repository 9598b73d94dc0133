"""Built-in pipelines (data): ``suturekit run --pipeline NAME`` finds NAME.toml here."""
