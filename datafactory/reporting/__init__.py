"""What the QA pages share: the page and its parts (:mod:`.html`), the matplotlib charts
(:mod:`.charts`) and the few raster drawings of images (:mod:`.images`).

The dataset page (:mod:`datafactory.report`), the flights page
(:mod:`datafactory.flights.report`) and the training page (:mod:`datafactory.train.qa`)
import from here; nothing here knows about a run directory.
"""
