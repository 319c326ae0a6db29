"""What talks to the world: Zenoh, the client library, the TUI, the messages, MCAP recordings, the live status."""
