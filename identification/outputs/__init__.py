"""What the commands write and read back: text, CSV and JSON files, atomic output sets, run records,
result comparison."""
