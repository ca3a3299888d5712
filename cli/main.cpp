// cider: the command-line tool (cider/cli.h holds the whole command line).
#include <string>
#include <vector>

#include "cider/cli.h"

int main(int argc, char** argv) { return cider::cli::run(std::vector<std::string>(argv + 1, argv + argc)); }
