"""The planning service (``multicup serve``): :class:`~multicup.service.handler.PlanService` answers
requests, :func:`~multicup.service.server.serve` runs it on a ZeroMQ REP socket. The client is
:mod:`multicup.service.client`; the protocol is :mod:`multicup.service.wire` and ``docs/integration.md``."""
