"""carctl as a system service: sd_notify, the service watchdog, logging, installation."""
