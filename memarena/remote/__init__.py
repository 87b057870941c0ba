"""Serving and reaching policies over WebSocket + msgpack."""
