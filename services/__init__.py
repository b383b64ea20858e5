"""twingrasp services: the bus, the service runtime, perception, planner, assignment, recorder."""
