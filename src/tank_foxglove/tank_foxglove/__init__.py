"""Live view of the tank line in Foxglove: the system topics over the Foxglove WebSocket
protocol, and operator commands published from the client.
"""
