"""Package of `gcs bench NAME` members: one module each with add_arguments(parser) and run(args)."""
