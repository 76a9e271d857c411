"""The HTTP routers, one per resource: each route is dependencies → one call into
:mod:`service.jobs` off the event loop → a response."""
