name: fc
