"""The EVT 3.0 codec and the EventPacket message reader: bytes in, events out (and back)."""
