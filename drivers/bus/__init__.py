"""The zenoh bus: sessions, messages and codecs, request/reply, liveliness, clients, serving."""
