"""``python -m worker.vision.learned``: install the model files (what ``make models`` runs)."""

from worker.vision.learned.models import main

main()
