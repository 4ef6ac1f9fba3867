"""The design core: moments, hull, certificate, SDPs, designs, acceptance, redesign."""
