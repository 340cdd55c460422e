"""The Dynamixel hardware path: control tables, the bus backend, and a virtual robot to test it on."""
