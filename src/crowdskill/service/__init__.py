"""The crowd's front door: an HTTP API for demonstration upload and skill queries."""
