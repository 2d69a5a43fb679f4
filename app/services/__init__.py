"""The service layer: functions on a SQLAlchemy Session, shared by the REST API and the viewer."""
