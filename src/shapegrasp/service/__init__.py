"""The grasp server and its wire format (docs/SERVER.md): :mod:`.server` keeps grippers, SDFs and
energy models loaded and answers plan and status requests over ZeroMQ; :mod:`.protocol` is the
message format it shares with :mod:`shapegrasp.client`."""
