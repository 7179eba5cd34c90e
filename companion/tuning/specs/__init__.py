"""Shipped tuning specifications (``adrc-sitl tune ... --spec NAME``)."""
