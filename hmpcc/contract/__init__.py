"""The contract between processes: the typed scenario, messages, key space and wire format."""
