"""Device drivers: pure wire codecs (``scip``, ``vesc_codec``) apart from their asyncio
transports (``hokuyo``, ``vesc``, ``gamepad``), so fakes, fuzzers and benches share the
very code that runs on the car."""
