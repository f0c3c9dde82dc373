// The heavy templates every test program shares (boxwood/extern_templates.hpp), compiled once for the suite
// rather than once per test file.
#define BOXWOOD_INSTANTIATE_TEMPLATES
#include "boxwood/extern_templates.hpp"
