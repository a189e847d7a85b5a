"""The paper's simulation studies: the Monte Carlo runner and the sensor and first-order studies."""
