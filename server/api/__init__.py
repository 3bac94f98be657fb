"""REST and websocket routes: thin, typed, and the only place errors become HTTP codes."""
