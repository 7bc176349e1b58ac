"""What the Python test peers share: a plain eclipse-zenoh client of one endpoint (client mode,
no scouting), as a ground station would connect to a vehicle."""

import json

import zenoh


def client(endpoint):
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)
