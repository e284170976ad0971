"""Jobs behind the CLI commands: validated config in, JSON-ready report and figure data out
(no file I/O; the CLI writes what they return)."""
