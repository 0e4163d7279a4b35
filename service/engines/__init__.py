"""Ways to run the one FastAPI app of service.main other than uvicorn (Ray Serve); each imports its engine lazily."""
