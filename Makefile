# pygadget2: "make" as GADGET-2 users know it.
#
#   make                     read Makefile.options, check it, generate its config, compile
#                            the kernels it uses (tiny runs, about a minute the first time)
#                            and write the launcher ./Gadget2
#   make OPTIONS=path        the same for another options file (e.g. your GADGET-2 Makefile)
#   make PYTHON=/path/python use that interpreter (default: ./.venv/bin/python if present)
#   make clean               remove ./Gadget2
#
# Then run as with GADGET-2:   mpirun -np 4 ./Gadget2 run.param [RestartFlag]

OPTIONS ?= Makefile.options
PYTHON  ?= $(shell if [ -x "$(CURDIR)/.venv/bin/python" ]; then echo "$(CURDIR)/.venv/bin/python"; else command -v python3; fi)
EXEC     = Gadget2

OPTIONS_ABS := $(abspath $(OPTIONS))
PYTHON_ABS  := $(shell command -v "$(PYTHON)" 2>/dev/null || echo "$(PYTHON)")

.PHONY: all clean check $(EXEC)

all: $(EXEC)

check:
	"$(PYTHON_ABS)" -m pygadget2.options --check "$(OPTIONS_ABS)"

$(EXEC):
	@test -f "$(OPTIONS_ABS)" || { echo "no options file $(OPTIONS_ABS)" >&2; exit 1; }
	"$(PYTHON_ABS)" -m pygadget2.options --check "$(OPTIONS_ABS)"
	"$(PYTHON_ABS)" -m pygadget2.warmup "$(OPTIONS_ABS)"
	@printf '%s\n' '#!/bin/sh' \
	  '# GADGET-2 style launcher written by make from $(OPTIONS_ABS).' \
	  '# Usage (as GADGET-2): mpirun -np N ./$(EXEC) <ParameterFile> [<RestartFlag>]' \
	  'exec "$(PYTHON_ABS)" -m pygadget2 --options "$(OPTIONS_ABS)" "$$@"' > $(EXEC).tmp
	@chmod +x $(EXEC).tmp
	@mv $(EXEC).tmp $(EXEC)
	@echo "wrote ./$(EXEC) (options: $(OPTIONS_ABS))"

clean:
	rm -f $(EXEC) $(EXEC).tmp
