"""Endpoint URLs (url.py, pure) and the sockets / serial ports behind them (io.py)."""

from bridge.endpoints.url import EndpointSpec, EndpointUrlError, parse_endpoint_url

__all__ = ["EndpointSpec", "EndpointUrlError", "parse_endpoint_url"]
