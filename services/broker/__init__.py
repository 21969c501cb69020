"""The plan broker (issue 4): tasks and plans, their validation and rendering, and (to come) the service."""
