"""The twingrasp message vocabulary: pydantic models, the topic registry and the wire codec."""
