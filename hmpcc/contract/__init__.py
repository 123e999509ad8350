"""The contract between processes, above the model.

- `scenario`: the typed scenario (loading, validation, resolution, writing, the built-in
  scenarios), and `scenario.model`, the model objects its sections describe;
- `messages`: every message as a typed frozen value;
- `wire`: each field's wire kind and its decoding checks;
- `protocol`: the key space and the msgpack envelope.
"""
