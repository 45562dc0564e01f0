"""Package of `gcs train NAME` members: one module each with add_arguments(parser) and run(args)."""
