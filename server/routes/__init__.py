"""The REST API, one module per resource (docs/api.md is the contract)."""
